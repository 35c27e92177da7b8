"""Benchmarks that print figures: the planner (`planner`, `bench planner`), the study runner
(`study`, `bench study`) and pomdp_py's POMCP side by side (`pomdp_py`, the `bench` extra)."""
