"""`pytest -m foreign`: the spacecraft noise floor on the logs other tools made is their noise.

For every foreign spacecraft case whose TRUTH.json gives the rate noise (``gyro_noise_rad_s``),
identification's white rate-noise estimate and the body rows' floor it implies,
√(Σ_j J_aj² 2σ²)/T, are within 25 % of the truth's (an aliased rotor torque, o1, is structure:
counted as noise it made the estimate 46× the truth). Clean logs stay clean (no effect, no
``unexplained`` entry).
"""
import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml

import foreign

pytestmark = pytest.mark.foreign


@pytest.fixture(scope="module")
def cases():
    if not (foreign.foreign_dir() / "ood.tar.gz").exists():
        pytest.skip(f"no foreign archives in {foreign.foreign_dir()}")
    d = tempfile.TemporaryDirectory()
    out = foreign.unpack(Path(d.name))
    yield {c.name: c for c in out}
    d.cleanup()


def _with_noise(cases):
    return sorted(n for n, c in cases.items()
                  if "gyro_noise_rad_s" in json.loads((c / "TRUTH.json").read_text())
                  and "inertia_kg_m2" in (c / "MODEL.yaml").read_text())


def test_spacecraft_floor_is_the_truths_noise(cases):
    names = _with_noise(cases)
    assert len(names) >= 4                 # o1..o4
    from ground.identify.cli import identify
    bad = []
    for n in names:
        c = cases[n]
        truth = json.loads((c / "TRUTH.json").read_text())
        sig = float(truth["gyro_noise_rad_s"])
        r = identify(c / "LOG.csv", c / "MODEL.yaml", None)
        est = np.asarray(r["noise"]["measurement_sigma"]["omega_rad_s"], float)
        J = np.asarray(yaml.safe_load((c / "MODEL.yaml").read_text())["inertia_kg_m2"], float)
        T = float(r["window_s"])
        floor_truth = np.sqrt((J ** 2) @ np.full(3, 2.0 * sig ** 2)) / T
        floor = np.array([j["noise_floor"] for j in r["noise"]["after"]
                          if j["channel"].startswith("torque_residual_")])
        for a in range(3):
            if abs(est[a] - sig) > 0.25 * sig:
                bad.append(f"{n}: rate noise axis {a} {est[a]:.3g} vs {sig:.3g}")
            if abs(floor[a] - floor_truth[a]) > 0.25 * floor_truth[a]:
                bad.append(f"{n}: body floor axis {a} {floor[a]:.3g} vs {floor_truth[a]:.3g}")
        if not truth["effects"]:
            if r["effects"] or r["unexplained"]:
                bad.append(f"{n}: clean log got {len(r['effects'])} effects, "
                           f"{len(r['unexplained'])} unexplained")
        else:
            if not r["unexplained"] and not r["effects"]:
                bad.append(f"{n}: effect neither found nor flagged")
    assert not bad, "; ".join(bad)
