"""The tests' helpers (not tests; pytest collects nothing here). Imported as ``support.<module>``:
pyproject's pytest ``pythonpath`` puts tests/ on sys.path.

- fmi_helpers: a real FMU opened with fmpy's FMU2Slave, its log captured;
- guard_harness, guard3_harness: raw ctypes hosts of the FMI 2.0 and FMI 3.0 guards (what they share:
  raw_fmu); guard_api:
  one interface over both (and PROBES, the per-FMU probes of the rule tests);
- state_envelope: the guards' header of a serialized FMU state, for crafted states;
- c_hosts: the C hosts of tests/c_host as fixtures (fmu_host, c_host3; tests/conftest.py registers them);
- host_cases, ssp_tools, host_venvs: paper case 2 for other hosts, the SSP tools' runs and their venvs
  (host_scripts/: the scripts those venvs run); ssd_text: SSD text for the SSP tests;
- cli_output, processes: what the commands print, the processes a test watches;
- unguarded_probe: one probe of tests/guard/test_unguarded.py, run as a script.
"""
