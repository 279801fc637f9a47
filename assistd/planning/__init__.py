"""Planning: from an event to a validated plan under the paper's ID-grounded contract.

``base``         PlanRequest, PlanResult, the Planner protocol, the payload and the modes
``contract``     the strict JSON Schema of :class:`assistd.types.Plan`
``prompts``      the prompt files in ``prompts/``, chat messages, the prompt version
``vlm``          the OpenAI-compatible chat-completions client (retries, deadline, presets)
``validate``     local validation before anything moves (and the grounding hook)
``vlm_planner``  client + prompts + validation
``rules``        the deterministic number-block planner (``arith`` evaluates expressions)
``replay``       answers from a recorded session
``payload``      the model's request: the images and the ID list of one event
``factory``      the planner a config names

Nothing is imported here, so importing a part does not load the others (httpx, cv2).
"""
