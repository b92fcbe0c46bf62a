"""Re-running the agent against logs: strict replay (CI), what-if re-evaluation, sweeps.

No model is loaded: VLM answers come from the log's ``/doraemon/vlm`` stream
and embeddings from its ``/doraemon/embedding`` stream.
"""
