"""Things that consume logs: measures, tables, plots.

Evaluators read step and episode records (plain dicts shaped like the log's
``/doraemon/step`` and ``/doraemon/episode`` records) and never import the
simulator or the agent, so they run in a core-only install.
"""
