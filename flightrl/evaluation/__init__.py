"""Evaluation: flying agents over seeded episodes and scoring them.

- `suites`: the suite tables (`STANDARD_SUITE`, `RC_HELI_SUITE`, `AH1S_SUITE`) as data;
- `agent`: what is flown (a controller, a policy file read once, a loaded policy, a factory);
- `scoring`: the metric kind and options of a reference, and one episode's metrics;
- `metrics`: the tracking metrics themselves, their aggregate and tables;
- `runner`: `evaluate` (one manoeuvre) and `run_suite` (a suite), serial or parallel;
- `parallel`: running tasks on Ray or local processes;
- `report`: the eval.json object, the summary tables and the output files;
- `fly`: one episode of a classical controller (`flightrl fly`).
"""
