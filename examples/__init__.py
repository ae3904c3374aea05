"""Examples for the teamgail tutorials (docs/custom_env.md); importable from the repository root."""
