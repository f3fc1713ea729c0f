"""tcsr's HTTP service: FastAPI routes, schemas, database, artifact store, queue.

Never imports torch: the API process stays light and validates uploads with the
solver's numpy-only input module.
"""
