"""A browser tab's worth of requests to the operator page, from a process of its own.

``assistd bench pipeline --ui`` runs this beside the daemon to measure what an open page costs
it: the state every 250 ms, the live image ``fps`` times a second, the event images when the
event changes — what ``assistd/data/ui/index.html`` asks for. On SIGTERM it prints how many
answers it had, as one JSON line.

    python -m assistd.bench.page_viewer URL FPS
"""

from __future__ import annotations

import json
import signal
import sys
import time
from types import FrameType

import httpx

STATE_PERIOD_S = 0.25


def view(url: str, fps: float) -> dict[str, int]:
    counts = {"state": 0, "live": 0, "event_images": 0, "errors": 0}
    stopping = False

    def stop(signum: int, frame: FrameType | None) -> None:
        nonlocal stopping
        stopping = True

    signal.signal(signal.SIGTERM, stop)
    next_state = next_live = time.monotonic()
    shown: str | None = None
    with httpx.Client(base_url=url, timeout=5.0) as client:
        while not stopping:
            now = time.monotonic()
            try:
                if now >= next_state:
                    next_state += STATE_PERIOD_S
                    state = client.get("/api/state").json()
                    counts["state"] += 1
                    event = state.get("last_event")
                    if event and event["event_id"] != shown:
                        shown = event["event_id"]
                        for name in ("pre", "post"):
                            if client.get(f"/api/event/{name}.jpg").status_code == 200:
                                counts["event_images"] += 1
                if now >= next_live:
                    next_live += 1.0 / fps
                    if client.get("/api/live.jpg").status_code == 200:
                        counts["live"] += 1
            except (httpx.HTTPError, ValueError):
                counts["errors"] += 1
            time.sleep(max(0.0, min(next_state, next_live) - time.monotonic()))
    return counts


def main() -> None:
    url, fps = sys.argv[1], float(sys.argv[2])
    print(json.dumps(view(url, fps)), flush=True)


if __name__ == "__main__":
    main()
