"""What every command line of the project shares: argument parsing that reports bad input in one
line (`options`), one log format, progress output, and SIGTERM as Ctrl-C (`signals`).

Below `cli/` (the commands themselves), so that the trainer and the benchmarks, which are commands
too, use it without importing a CLI module.
"""
