"""The control laws run in plain Python (NUMBA_DISABLE_JIT=1) and give the compiled result.

MIL journal case 1 (4 wheels, wheel 3 failed), shortened to its first 900 s: the ICL switch
(lambda_min >= lambda_bar at 720.1 s, with the guidance's switch to nadir at 720 s) and 180 s of
learning after it (theta_hat_3 from 1 down to about 0.36) are inside, at about a minute of plain
Python. Each run is its own process (the JIT switch is read at numba's import); the whole time
series of theta_hat and of the attitude error sigma_BR must agree within 1e-9 (measured: theta_hat
bit for bit, sigma_BR within 1e-16, from the guidance's trigonometry).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
DURATION_S = 900.0

_RUN = r"""
import dataclasses, sys
import numpy as np
from flightsw import kernels
from ground.mil import run_mil
from ground.scenario import load_scenario
sc = load_scenario("journal-case1")
sc = dataclasses.replace(sc, file=dataclasses.replace(sc.file, duration_s=float(sys.argv[1])))
r = run_mil(sc, quiet=True)
np.save(sys.argv[2], r.ts.table())
print("jit" if kernels.JIT else "python")
"""


def _mil(tmp_path, jit_switched, jit: bool) -> np.ndarray:
    out = tmp_path / ("jit.npy" if jit else "python.npy")
    jit_switched(_RUN, [DURATION_S, out], jit, timeout_s=1200)
    return np.load(out)


@pytest.mark.slow
def test_mil_case1_plain_python_equals_compiled(tmp_path, jit_switched):
    from ground.timeseries import columns
    names = columns(4)
    compiled = _mil(tmp_path, jit_switched, jit=True)
    plain = _mil(tmp_path, jit_switched, jit=False)
    assert compiled.shape == plain.shape == (int(DURATION_S / 0.1) + 1, len(names))

    def cols(prefix):
        return [names.index(f"{prefix}{i}") for i in range(1, 5 if prefix == "theta_hat" else 4)]
    th, sig = cols("theta_hat"), cols("sigma_BR")
    # the stretch compared really exercises learning: ICL switched on, wheel 3 being found
    icl = compiled[:, names.index("icl_active")]
    assert icl[-1] == 1.0 and icl[0] == 0.0
    assert compiled[-1, th[2]] < 0.5 < 0.99 < compiled[0, th[2]]
    assert np.all(np.isfinite(plain))
    np.testing.assert_allclose(plain[:, th], compiled[:, th], rtol=0, atol=1e-9)
    np.testing.assert_allclose(plain[:, sig], compiled[:, sig], rtol=0, atol=1e-9)
    np.testing.assert_allclose(plain[:, names.index("lambda_min")], compiled[:, names.index("lambda_min")],
                               rtol=1e-9, atol=0)
