"""The loop: one asyncio event loop under one supervisor, and the stages it drives.

``pipeline``          wires the stages of a config (capture, monitor, controller, arm, sinks)
``monitor_stage``     frames to the event monitor (or the always-on trigger), snapshots out
``controller_wiring`` builds the controller with its parser, planner, robot phase and sinks
``decision_text``     one readable line per decision
``supervisor``        starts, restarts and stops them in order; systemd notifications
``controller``        the decision stage: an event's parse, plan, re-check and robot phase
``robot_phase``       grounding, execution and verification of one plan on the arm
``controller_step``   one robot phase: ground, execute, observe, verify, with retries and recovery
``session_sink``      each decision's files in the session
``latest_frame``      the newest frame, for stages that look now rather than at a snapshot
"""
