"""The wheel log a real `flightsw run` writes (subprocess, builtin EPOS4 emulator on a virtual
CAN bus) is accepted by `groundsim identify` as it is."""
import json
import subprocess
import sys
import uuid
from pathlib import Path

from identify_gen import wheel_model_yaml

ROOT = Path(__file__).resolve().parents[2]


def test_flightsw_run_wheel_log_accepted(tmp_path):
    logs = tmp_path / "logs"
    cfg = tmp_path / "flightsw.yaml"
    cfg.write_text(f"""
scheduler:
  base_period_s: 0.05
  clock: wall
  cpu_affinity: []
  policy: other
  mlockall: false
  rate_groups:
    - {{name: io, divisor: 1, offset: 0, tasks: [wheels], budget_s: 0.02}}
telemetry: {{host: 127.0.0.1, port: 0, period_s: 1.0}}
logging: {{dir: {logs}, level: info, flush_period_s: 1.0}}
can: {{interface: rwhil-emulated, channel: idtest-{uuid.uuid4().hex}, options: {{truth: builtin}}}}
""")
    p = subprocess.run([sys.executable, "-m", "flightsw.cli", "run", "--config", str(cfg),
                        "--duration", "3"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    files = sorted(logs.glob("wheels-*.csv"), key=lambda f: len(f.read_text().splitlines()))
    assert files, "flightsw run wrote no wheel log"
    log = files[-1]
    assert len(log.read_text().splitlines()) > 20
    model = tmp_path / "model.yaml"
    wheel_model_yaml(model, "velocity")
    out = tmp_path / "out"
    q = subprocess.run([sys.executable, "-m", "ground.cli", "identify", str(log), "--model",
                        str(model), "--out", str(out)], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert q.returncode == 0, q.stderr
    r = json.loads((out / "identification.json").read_text())
    assert r["level"] == "wheel" and len(r["error_before"]["per_wheel"]["velocity_rad_s"]) == 4
