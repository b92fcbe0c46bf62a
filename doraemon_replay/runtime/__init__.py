"""How work runs: the executors (local processes, Ray), pacing of API calls, thread
limits and signal handling."""
