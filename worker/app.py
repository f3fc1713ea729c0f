"""The workers' Celery app, built from the environment's settings.

`tcsr worker` runs it; `celery -A worker.app worker` works as well.
"""

from __future__ import annotations

from service.queue import make_celery
from service.settings import get_settings

app = make_celery(get_settings())
