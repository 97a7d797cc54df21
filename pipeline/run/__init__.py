"""Orchestration: the plan, the Prefect flows (the only Prefect importer), the local server, the warm runner and a run's launch."""
