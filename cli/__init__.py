"""The `tcsr` console script: one click group (cli.main) with a module per group of
subcommands: cli.local (reconstruct, evaluate, sample), cli.server (serve, worker)
and cli.client (submit, status, download, token).

cli/ may import solver, service and worker; nothing imports cli. Each command
imports its heavy modules (torch, uvicorn, celery) only when it runs, so that
`tcsr --help` stays fast.
"""
