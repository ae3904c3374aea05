"""The project's own error type: every problem a user can cause is raised as a TeamGailError."""


class TeamGailError(Exception):
    """A user-facing error whose message is one sentence naming the problem (the CLI prints it, exit 2)."""
