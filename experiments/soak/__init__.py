"""The crash soak's parts (experiments/crash_soak.py runs them): processes killed, files checked, runs compared."""
