"""tcsr's workers: Celery tasks that run the solver on queued jobs."""
