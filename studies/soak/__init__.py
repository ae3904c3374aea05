"""The crash soak's parts (studies/crash_soak.py runs them): processes killed, files checked, runs compared."""
