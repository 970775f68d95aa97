"""Fed a scenario: resolve and validate it, set a run up, run it in-process or supervise the DDS
graph, record it and summarise it (`run_formation.py`)."""
