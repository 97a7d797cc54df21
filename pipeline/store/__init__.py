"""The database and the files beside it: engines, read-only access, ingest, the run log, and the load/store half of analyses, grids, forecasts and design."""
