"""One runner per stage of ``dlo-jax``: ``pipeline`` validates the whole config
(``preflight`` adds the machine's memory, disk and paths) and runs generate, ``model``
(train, eval_model) or ``control`` (closed-loop trials)."""
