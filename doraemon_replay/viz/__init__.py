"""The Rerun view: what the agent saw, remembered and decided. Imported lazily (the viz extra)."""
