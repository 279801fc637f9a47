"""Train the symbol reader's network from font files Debian ships; writes its weights file.

Every symbol is printed with Pillow in the :data:`TRAIN` faces (none of them a family the
simulator prints blocks with: those, in ``assistd/data/fonts``, stay held out), at random
sizes, offsets and small tilts, on random face and ink colours, then degraded as a D435i's
rectified view of a 30 mm block at 0.5–0.7 m comes out: down to 16–44 px, re-warped with a
misregistered corner, blurred, shaded and noisy. Each sample's four quarter turns are labelled
with what they show (a 6 upside down is a 9; a 7 on its side is *reject*), so the network
learns which turn is upright. Letters, blanks and half-covered faces are *reject* too.
:data:`VALIDATION` families are left out of training and pick the confidence floor.

Run (once: ``apt-get install`` the packages in :data:`PACKAGES`)::

    python tools/train_symbol_reader.py        # about 3 minutes on 2 cores
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from multiprocessing import Pool
from pathlib import Path

import cv2
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from assistd.perception.glyph_features import CROP_PX, FEATURE_VERSION, glyph_image, turn_features
from assistd.perception.symbols import REJECT, SYMBOLS

PACKAGES = (
    "fonts-dejavu-core fonts-urw-base35 fonts-freefont-ttf fonts-cmu fonts-open-sans "
    "fonts-lato fonts-firacode fonts-go fonts-cantarell fonts-clear-sans fonts-inconsolata "
    "fonts-linuxlibertine fonts-adf-gillius fonts-quicksand fonts-adf-accanthis "
    "fonts-adf-baskervald fonts-adf-berenis fonts-adf-ikarius fonts-adf-irianis "
    "fonts-adf-libris fonts-adf-mekanus fonts-adf-romande fonts-adf-switzera fonts-adf-tribun "
    "fonts-adf-universalis fonts-adf-verana fonts-anonymous-pro fonts-allerta "
    "fonts-averia-sans-gwf fonts-agave fonts-jetbrains-mono fonts-oxygen fonts-sil-charis "
    "fonts-ebgaramond fonts-courier-prime fonts-noto-mono fonts-paratype fonts-inter "
    "fonts-manrope fonts-mononoki fonts-ocr-a fonts-ocr-b fonts-fantasque-sans fonts-tuffy "
    "fonts-vollkorn fonts-staypuft fonts-3270"
)
_F = "/usr/share/fonts/"
TRAIN = (
    "truetype/dejavu/DejaVuSans.ttf", "truetype/dejavu/DejaVuSans-Bold.ttf",
    "truetype/dejavu/DejaVuSerif.ttf", "truetype/dejavu/DejaVuSerif-Bold.ttf",
    "truetype/dejavu/DejaVuSansMono.ttf", "truetype/dejavu/DejaVuSansMono-Bold.ttf",
    "opentype/urw-base35/NimbusSans-Regular.otf", "opentype/urw-base35/NimbusSans-Bold.otf",
    "opentype/urw-base35/NimbusRoman-Regular.otf", "opentype/urw-base35/NimbusRoman-Bold.otf",
    "opentype/urw-base35/NimbusMonoPS-Regular.otf", "opentype/urw-base35/NimbusMonoPS-Bold.otf",
    "opentype/urw-base35/URWGothic-Book.otf", "opentype/urw-base35/URWGothic-Demi.otf",
    "opentype/urw-base35/C059-Roman.otf", "opentype/urw-base35/C059-Bold.otf",
    "opentype/urw-base35/P052-Roman.otf", "opentype/urw-base35/P052-Bold.otf",
    "opentype/urw-base35/URWBookman-Light.otf", "opentype/urw-base35/URWBookman-Demi.otf",
    "truetype/freefont/FreeSans.ttf", "truetype/freefont/FreeSansBold.ttf",
    "truetype/freefont/FreeSerif.ttf", "truetype/freefont/FreeMonoBold.ttf",
    "truetype/cmu/cmunrm.ttf", "truetype/cmu/cmunbx.ttf", "truetype/cmu/cmunss.ttf",
    "truetype/cmu/cmunsx.ttf", "truetype/cmu/cmuntt.ttf", "truetype/cmu/cmunbmr.ttf",
    "truetype/open-sans/OpenSans-Regular.ttf", "truetype/open-sans/OpenSans-Bold.ttf",
    "truetype/open-sans/OpenSans-ExtraBold.ttf",
    "truetype/lato/Lato-Regular.ttf", "truetype/lato/Lato-Bold.ttf",
    "truetype/lato/Lato-Black.ttf",
    "truetype/firacode/FiraCode-Regular.ttf", "truetype/firacode/FiraCode-Bold.ttf",
    "truetype/clear-sans/ClearSans-Regular.ttf", "truetype/clear-sans/ClearSans-Bold.ttf",
    "truetype/inconsolata/Inconsolata.otf",
    "opentype/linux-libertine/LinLibertine_R.otf", "opentype/linux-libertine/LinLibertine_RB.otf",
    "opentype/linux-libertine/LinBiolinum_R.otf", "opentype/linux-libertine/LinBiolinum_RB.otf",
    "truetype/adf/AccanthisADFStd-Regular.otf", "truetype/adf/BaskervaldADFStd-Bold.otf",
    "truetype/adf/BerenisADFPro-Regular.otf", "truetype/adf/IkariusADFStd-Regular.otf",
    "truetype/adf/IrianisADFStd-Bold.otf", "truetype/adf/LibrisADFStd-Regular.otf",
    "truetype/adf/MekanusADFStd-Regular.otf", "truetype/adf/RomandeADFStd-DemiBold.otf",
    "truetype/adf/SwitzeraADF-Regular.otf", "truetype/adf/SwitzeraADF-Bold.otf",
    "truetype/adf/TribunADFStd-Regular.otf", "truetype/adf/UniversalisADFStd-Regular.otf",
    "truetype/adf/Verana-Regular.otf", "truetype/adf/VeranaSans-Bold.otf",
    "truetype/anonymous-pro/Anonymous Pro.ttf", "truetype/anonymous-pro/Anonymous Pro B.ttf",
    "opentype/allerta/allerta_medium.otf", "truetype/averia-gwf/AveriaSansGWF-Regular.ttf",
    "truetype/agave/agave-r-autohinted.ttf", "truetype/jetbrains-mono/JetBrainsMono-Regular.ttf",
    "truetype/jetbrains-mono/JetBrainsMono-ExtraBold.ttf", "truetype/oxygen/Oxygen-Sans.ttf",
    "truetype/oxygen/OxygenMono-Regular.ttf", "truetype/charis/CharisSIL-Regular.ttf",
    "truetype/charis/CharisSIL-Bold.ttf", "opentype/ebgaramond/EBGaramond12-Regular.otf",
    "opentype/courier-prime/Courier Prime.otf",
    "opentype/courier-prime/Courier Prime Sans Bold.otf",
    "truetype/noto/NotoMono-Regular.ttf", "truetype/paratype/PTS55F.ttf",
    "truetype/paratype/PTS75F.ttf", "truetype/paratype/PTF55F.ttf", "truetype/paratype/PTM55F.ttf",
    "opentype/inter/Inter-Regular.otf", "opentype/inter/Inter-Bold.otf",
    "opentype/inter/Inter-Light.otf", "truetype/manrope/Manrope-Medium.ttf",
    "truetype/manrope/Manrope-ExtraBold.ttf", "truetype/mononoki/mononoki-Regular.ttf",
    "truetype/ocr-a/OCRA.ttf", "opentype/ocr-b/OCRB.otf",
    "opentype/fantasque-sans/Normal/OTF/FantasqueSansMono-Regular.otf",
    "truetype/tuffy/Tuffy.ttf", "truetype/vollkorn/Vollkorn-Regular.ttf",
    "truetype/vollkorn/Vollkorn-Black.ttf", "truetype/staypuft/StayPuft.ttf",
    "truetype/3270/3270-Regular.ttf",
)  # fmt: skip
VALIDATION = (
    "fonts-go/Go-Regular.ttf", "fonts-go/Go-Bold.ttf", "fonts-go/Go-Mono.ttf",
    "opentype/cantarell/Cantarell-Regular.otf", "opentype/cantarell/Cantarell-Bold.otf",
    "truetype/adf/GilliusADF-Regular.otf", "truetype/adf/GilliusADF-Bold.otf",
    "truetype/quicksand/Quicksand-Regular.ttf", "truetype/quicksand/Quicksand-Bold.ttf",
)  # fmt: skip

FORMS: dict[str, tuple[str, ...]] = {s: (s,) for s in "0123456789="} | {
    "+": ("+",),
    "-": ("-", "\u2212"),
    "*": ("\u00d7", "*"),
    "/": ("\u00f7", "/"),
}
"""What each symbol is printed as; the first form is the usual one on blocks."""
LETTERS = "ACEFHKMNPRUVWYaehkmnrw&#%?@$"
"""Printed characters that are no symbol (none that looks like one: no O, I, l, S, Z, B, X)."""

_BIG = 4 * CROP_PX
_CLASSES = (*SYMBOLS, REJECT)


def turned_label(symbol: str, form: str, turn: int, underlined: bool, round_zero: bool) -> str:
    """What a printed ``form`` of ``symbol`` shows after ``turn`` quarter turns."""
    if turn == 0:
        return symbol
    if form in "+\u00d7*":
        return symbol  # the same at every turn
    if turn == 2:
        if form in "08-\u2212=\u00f7/":
            return symbol
        if symbol in "69" and not underlined:
            return "9" if symbol == "6" else "6"
        return REJECT
    if symbol == "0" and round_zero:
        return "0"
    return REJECT


def _font(path: str, digit_height_px: float) -> ImageFont.FreeTypeFont:
    probe = ImageFont.truetype(path, 100)
    box = probe.getbbox("0")
    return ImageFont.truetype(path, max(6, round(100 * digit_height_px / (box[3] - box[1]))))


def render(
    path: str, text: str, rng: np.random.Generator, underline: bool, legible: bool = False
) -> np.ndarray:
    """One rectified top face (``CROP_PX`` square, BGR) printed with ``text``; ``legible``
    leaves out the covered faces and the smallest views (further than 0.7 m)."""
    face = rng.uniform(110, 245, 3)
    ink = rng.uniform(10, 90, 3) * rng.uniform(0.4, 1.0, 3)
    if rng.random() < 0.08:
        face, ink = ink * 0.8, face  # light print on a dark face
    font = _font(path, rng.uniform(0.36, 0.72) * _BIG)
    canvas = Image.new("L", (_BIG * 2, _BIG * 2), 0)
    draw = ImageDraw.Draw(canvas)
    if text:
        draw.text((_BIG // 2, _BIG // 2), text, font=font, fill=255)
    mask = np.asarray(canvas, np.float32) / 255.0
    ys, xs = np.nonzero(mask > 0.5)
    if len(ys) and underline:
        x0, x1, y1 = xs.min(), xs.max(), ys.max()
        gh = y1 - ys.min()
        w = (x1 - x0) * rng.uniform(0.6, 1.0)
        cx = (x0 + x1) / 2
        t = max(2, int(gh * rng.uniform(0.06, 0.1)))
        y = int(y1 + gh * rng.uniform(0.08, 0.16))
        mask[y : y + t, int(cx - w / 2) : int(cx + w / 2)] = 1.0
        ys, xs = np.nonzero(mask > 0.5)
    if len(ys):
        cy, cx = (ys.min() + ys.max()) / 2, (xs.min() + xs.max()) / 2
    else:
        cy = cx = _BIG
    jitter = rng.uniform(-0.07, 0.07, 2) * _BIG
    scale = 1.0
    if text == "*" and len(ys):  # an asterisk is small in a font; a block prints it large
        scale = rng.uniform(0.3, 0.5) * _BIG / max(ys.max() - ys.min(), 1)
    m = cv2.getRotationMatrix2D((float(cx), float(cy)), float(rng.uniform(-7, 7)), scale)
    m[:, 2] += np.array([_BIG / 2 - cx, _BIG / 2 - cy]) + jitter
    mask = cv2.warpAffine(mask, m, (_BIG, _BIG))
    img = face[None, None, :] * (1 - mask[..., None]) + ink[None, None, :] * mask[..., None]
    if rng.random() < 0.7:  # the bevelled rim
        r = int(rng.uniform(0.01, 0.06) * _BIG)
        rim = face * rng.uniform(0.7, 0.9)
        img[:r], img[-r:], img[:, :r], img[:, -r:] = rim, rim, rim, rim
    if rng.random() < 0.3:  # a sliver of the block's side or the table
        r = max(1, int(rng.uniform(0.005, 0.05) * _BIG))
        side = rng.uniform(30, 200, 3)
        _paint_edge(img, int(rng.integers(4)), r, side)
    if not legible and rng.random() < 0.05:  # half covered (a finger, a neighbour)
        img = _cover(img, rng)
    # As seen: the face at its native size, re-warped by a rectification that is off by a bit.
    native = int(rng.integers(24, 41) if legible else rng.integers(16, 45))
    small = cv2.resize(img.astype(np.float32), (native, native), interpolation=cv2.INTER_AREA)
    src = np.array([[0, 0], [native, 0], [native, native], [0, native]], np.float32)
    src += rng.normal(0, 0.04 * native, src.shape).astype(np.float32)
    dst = np.array([[0, 0], [CROP_PX, 0], [CROP_PX, CROP_PX], [0, CROP_PX]], np.float32)
    h = cv2.getPerspectiveTransform(src, dst)
    crop = cv2.warpPerspective(small, h, (CROP_PX, CROP_PX), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REPLICATE)  # fmt: skip
    sigma = rng.uniform(0.0, 1.1)
    if sigma > 0.2:
        crop = cv2.GaussianBlur(crop, (0, 0), sigma)
    gy, gx = np.mgrid[0:CROP_PX, 0:CROP_PX] / CROP_PX - 0.5
    shade = 1 + rng.uniform(-0.2, 0.2) * gx + rng.uniform(-0.2, 0.2) * gy
    crop = crop * (shade * rng.uniform(0.6, 1.15))[..., None]
    crop = crop + rng.normal(0, rng.uniform(0, 6), crop.shape)
    return np.clip(crop, 0, 255).astype(np.uint8)


def _cover(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Over half the face hidden: no symbol to read (*reject*)."""
    share = rng.uniform(0.4, 0.7)
    colour = rng.uniform(60, 220, 3)
    out = img.copy()
    _paint_edge(out, int(rng.integers(4)), int(share * _BIG), colour)
    return out


def _paint_edge(img: np.ndarray, edge: int, width: int, colour: np.ndarray) -> None:
    """Paint a band ``width`` px wide along one edge (0 top, 1 bottom, 2 left, 3 right)."""
    band = {0: np.s_[:width], 1: np.s_[-width:], 2: np.s_[:, :width], 3: np.s_[:, -width:]}
    img[band[edge]] = colour


def _samples(job: tuple[str, int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Feature rows, labels (class index) and per-row group (sample index) for one font."""
    path, per_form, seed = job
    rng = np.random.default_rng(seed)
    probe = ImageFont.truetype(path, 100)
    zero = probe.getbbox("0")
    round_zero = (zero[3] - zero[1]) / max(zero[2] - zero[0], 1) < 1.15
    rows, labels, groups = [], [], []
    items: list[tuple[str, str, bool]] = []
    for symbol, forms in FORMS.items():
        for i, form in enumerate(forms):
            if not _has(probe, form):
                continue
            n = per_form if i == 0 else per_form // 2
            if symbol in "69":
                n *= 2  # the underline against its overline (turned) is a small feature
            for _ in range(n):
                items.append((symbol, form, symbol in "69" and rng.random() < 0.6))
    items += [(REJECT, c, False) for c in LETTERS for _ in range(max(2, per_form // 6))]
    items += [(REJECT, "", False)] * (per_form // 2)
    for k, (symbol, form, underlined) in enumerate(items):
        covered_before = rng.random()
        crop = render(path, form, rng, underlined)
        glyph = glyph_image(crop)
        if glyph is None:
            continue
        features = turn_features(glyph)
        for turn in range(4):
            label = (
                REJECT
                if symbol == REJECT
                else turned_label(symbol, form, turn, underlined, round_zero)
            )
            rows.append(features[turn])
            labels.append(_CLASSES.index(label))
            groups.append(k)
        del covered_before
    return np.stack(rows), np.array(labels, np.int16), np.array(groups, np.int32)


def _has(font: ImageFont.FreeTypeFont, char: str) -> bool:
    """Whether the font draws ``char`` itself (a missing glyph draws as .notdef)."""
    mask = font.getmask(char)
    if mask.getbbox() is None:
        return False
    notdef = font.getmask("\uffff")
    return bool(mask.size != notdef.size or bytes(mask) != bytes(notdef))


def build(paths: tuple[str, ...], per_form: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    jobs = [(_F + p, per_form, seed + i) for i, p in enumerate(paths)]
    with Pool(os.cpu_count() or 1) as pool:
        parts = pool.map(_samples, jobs)
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def train(
    x: np.ndarray, y: np.ndarray, hidden: int, epochs: int, seed: int
) -> dict[str, np.ndarray]:
    """A one-hidden-layer ReLU network, softmax cross-entropy, Adam, in numpy."""
    rng = np.random.default_rng(seed)
    mean = x.mean(axis=0)
    scale = 1.0 / np.maximum(x.std(axis=0), 1e-3)
    xs = ((x - mean) * scale).astype(np.float32)
    n, d = xs.shape
    c = len(_CLASSES)
    params = {
        "w1": rng.normal(0, math.sqrt(2 / d), (d, hidden)).astype(np.float32),
        "b1": np.zeros(hidden, np.float32),
        "w2": rng.normal(0, math.sqrt(1 / hidden), (hidden, c)).astype(np.float32),
        "b2": np.zeros(c, np.float32),
    }
    m = {k: np.zeros_like(v) for k, v in params.items()}
    v = {k: np.zeros_like(p) for k, p in params.items()}
    step, batch, decay = 0, 256, 1e-4
    for epoch in range(epochs):
        lr = 2e-3 * (0.5 ** (epoch / max(1, epochs // 4)))
        order = rng.permutation(n)
        loss_sum = 0.0
        for start in range(0, n, batch):
            idx = order[start : start + batch]
            xb, yb = xs[idx], y[idx]
            h = xb @ params["w1"] + params["b1"]
            a = np.maximum(h, 0)
            logits = a @ params["w2"] + params["b2"]
            logits -= logits.max(axis=1, keepdims=True)
            p = np.exp(logits)
            p /= p.sum(axis=1, keepdims=True)
            loss_sum += float(-np.log(p[np.arange(len(yb)), yb] + 1e-9).sum())
            g = p
            g[np.arange(len(yb)), yb] -= 1
            g /= len(yb)
            grads = {"w2": a.T @ g + decay * params["w2"], "b2": g.sum(axis=0)}
            ga = g @ params["w2"].T
            ga[h <= 0] = 0
            grads["w1"] = xb.T @ ga + decay * params["w1"]
            grads["b1"] = ga.sum(axis=0)
            step += 1
            for k in params:
                m[k] = 0.9 * m[k] + 0.1 * grads[k]
                v[k] = 0.999 * v[k] + 0.001 * grads[k] ** 2
                mh = m[k] / (1 - 0.9**step)
                vh = v[k] / (1 - 0.999**step)
                params[k] -= (lr * mh / (np.sqrt(vh) + 1e-8)).astype(np.float32)
        print(f"epoch {epoch + 1}/{epochs}: loss {loss_sum / n:.4f}", flush=True)
    return {"mean": mean.astype(np.float32), "scale": scale.astype(np.float32), **params}


def _validation_job(job: tuple[str, str, int, int]) -> list[tuple[str, str | None, float]]:
    """(truth, read, confidence) for faces of one font, each at a random quarter turn."""
    path, weights, per_form, seed = job
    from assistd.perception.symbols import SymbolModel, SymbolReader

    reader = SymbolReader(SymbolModel(Path(weights)), min_confidence=0.0, prefer_upright=False)
    rng = np.random.default_rng(seed)
    probe = ImageFont.truetype(path, 100)
    out = []
    for symbol, forms in FORMS.items():
        for form in forms:
            if not _has(probe, form):
                continue
            for _ in range(per_form):
                crop = render(path, form, rng, underline=symbol in "69", legible=True)
                crop = np.ascontiguousarray(np.rot90(crop, int(rng.integers(4))))
                reading = reader.read(crop)
                out.append((symbol, reading.best or None, reading.confidence))
    return out


def evaluate(paths: tuple[str, ...], weights: Path, per_form: int, seed: int) -> None:
    """Read-right / misread / abstained shares on held-out faces, per confidence floor."""
    jobs = [(_F + p, str(weights), per_form, seed + 1000 + i) for i, p in enumerate(paths)]
    with Pool(os.cpu_count() or 1) as pool:
        results = [r for part in pool.map(_validation_job, jobs) for r in part]
    n = len(results)
    misreads: dict[str, int] = {}
    for t, r, c in results:
        if c >= 0.8 and r != t:
            misreads[f"{t}->{r}"] = misreads.get(f"{t}->{r}", 0) + 1
    per_symbol = {s: sum(1 for t, r, c in results if t == s and r == s and c >= 0.8)
                  / max(1, sum(1 for t, _, _ in results if t == s)) for s in SYMBOLS}  # fmt: skip
    print("read right at 0.8 per symbol:", {k: f"{v:.0%}" for k, v in per_symbol.items()})
    print("misreads at 0.8:", misreads)
    for floor in (0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95):
        right = sum(1 for t, r, c in results if c >= floor and r == t)
        wrong = [(t, r) for t, r, c in results if c >= floor and r != t]
        print(f"floor {floor:.2f}: right {right / n:.1%}  misread {len(wrong) / n:.2%}  "
              f"abstain {(n - right - len(wrong)) / n:.1%}  {sorted(set(wrong))[:12]}")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-form", type=int, default=30, help="samples per font and glyph")
    parser.add_argument("--hidden", type=int, default=128)
    parser.add_argument("--epochs", type=int, default=16)
    parser.add_argument("--seed", type=int, default=1)
    default_out = Path(__file__).resolve().parent.parent / "assistd/data/symbols/reader.npz"
    parser.add_argument("--out", type=Path, default=default_out)
    parser.add_argument("--evaluate-only", action="store_true")
    args = parser.parse_args()
    if args.evaluate_only:
        evaluate(VALIDATION, args.out, 12, args.seed)
        return
    t0 = time.perf_counter()
    x, y = build(TRAIN, args.per_form, args.seed)
    print(f"{len(y)} training rows from {len(TRAIN)} faces ({time.perf_counter() - t0:.0f} s)")
    weights = train(x, y, args.hidden, args.epochs, args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        args.out,
        feature_version=np.array(FEATURE_VERSION),
        classes=np.array(_CLASSES),
        **{k: v.astype(np.float16).astype(np.float32) for k, v in weights.items()},
    )
    meta = {
        "train": list(TRAIN),
        "validation": list(VALIDATION),
        "per_form": args.per_form,
        "hidden": args.hidden,
        "epochs": args.epochs,
        "seed": args.seed,
        "rows": len(y),
    }
    args.out.with_suffix(".json").write_text(json.dumps(meta, indent=1) + "\n")
    size_kb = args.out.stat().st_size // 1024
    print(f"wrote {args.out} ({size_kb} kB) in {time.perf_counter() - t0:.0f} s")
    evaluate(VALIDATION, args.out, 12, args.seed)


if __name__ == "__main__":
    main()
