"""Build scripts for the project's FMUs (pythonfmu)."""
