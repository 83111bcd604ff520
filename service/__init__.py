"""The planner service: FastAPI over the planner's policy interface, with a SQLite mission log.

`service.main.create_app()` assembles the app; `uav-search serve` runs it under uvicorn.
Importing this package is cheap: nothing is built until the app's lifespan starts.
"""
