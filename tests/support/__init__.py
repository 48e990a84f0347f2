"""The tests' helpers (not tests): FMU openers and the guards' ctypes harnesses, the C and SSP
hosts' cases, the host tools' venvs, what the commands print. Imported as ``support.<module>``
(pyproject's pytest ``pythonpath`` puts tests/ on sys.path)."""
