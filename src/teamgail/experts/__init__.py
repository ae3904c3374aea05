"""Expert heuristics (ENVS.md §6): centralised team controllers that read only the agents observations."""
