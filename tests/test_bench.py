"""Issue 7: the benchmark command runs and reports every figure (targets are checked in the
benchmark itself, never here: timings on these machines are noisy)."""
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_bench_command_writes_every_figure(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "cstr_cosim", "--artifacts", str(tmp_path), "bench",
                           "--repeats", "1", "--sweep-runs", "4"], capture_output=True, text=True,
                          timeout=900, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((tmp_path / "bench" / "bench.json").read_text())
    for key in ("master_over_floor", "speedup_vs_simulate_ssp", "sweep_efficiency_2_workers"):
        assert isinstance(doc[key], float) and doc[key] > 0, key
    assert doc["master_step_s"] > 0 and doc["floor_step_s"] > 0
    assert set(doc["fmu_load_instantiate_s"]) == {"reactor", "controller"}
    assert "master / floor" in proc.stdout and "speedup vs simulate_ssp" in proc.stdout
