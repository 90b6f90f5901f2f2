"""The host the runtime runs on: child processes that die with their parent, real-time settings."""
