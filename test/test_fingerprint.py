"""
The numbers of a run are the same on every machine: fingerprints of short runs, stored.

A switching law amplifies round-off: a product or a solve whose last bit depends on which BLAS
kernel the processor gets changes SMC's command series within a second (docs/benchmarks.md,
"Digits that hold on any machine"). Nothing in the loop goes through BLAS or LAPACK
(``core/linalg.py``, ``core/plant_kernel.py``), so the command series of these runs hash to the
values below on any x86-64 machine with this package's pinned wheels, whatever
``OPENBLAS_CORETYPE`` says; the check by hand with the variable changed is in
docs/benchmarks.md.

A change of the model, the laws, the references or the integration changes a fingerprint on
purpose: then regenerate the values here (``FINGERPRINTS``: sha256 of the little-endian float64
bytes of ``u``, the applied torques, row by row), the figures and the digits of the docs, and
say so in CHANGELOG.rst.
"""

from __future__ import annotations

import numpy as np
import pytest

from reconfig_insmc.core.config import load_arm_config
from reconfig_insmc.core.metrics import fingerprint
from reconfig_insmc.core.simulation import clear_shared_tracks, simulate

DURATION_S = 1.0
FINGERPRINTS = {
    ("a", "smc"): "9be8d5c8b5687cbe2ce1dea0758b5ccb6f3faa1353e5f065bdb44bee393cf040",
    ("c6", "smc"): "2363d2175c4aa486ed6e577557de7b4e084ae6454aac499eea8e77a5b648cfcb",
    ("a", "insmc"): "410477fade2f6eeb2b9ce185c307cb47616095b5101586a7e4aa58286673d8bb",
}


@pytest.mark.parametrize("config,controller", sorted(FINGERPRINTS))
def test_a_short_run_has_its_stored_fingerprint(config, controller):
    clear_shared_tracks()
    arrays, _, counters = simulate(load_arm_config(config), controller, DURATION_S)
    assert counters["aborted"] is None
    assert arrays["u"].shape == (round(DURATION_S * 1000), load_arm_config(config).n)
    assert fingerprint(arrays["u"]) == FINGERPRINTS[(config, controller)]


def test_the_fingerprint_sees_one_bit():
    """The hash tells apart two series that differ in the last bit of one entry."""
    import hashlib

    u = np.linspace(-1.0, 1.0, 200).reshape(100, 2)
    assert fingerprint(u) == hashlib.sha256(u.astype("<f8").tobytes()).hexdigest()
    v = u.copy()
    v[37, 1] = np.nextafter(v[37, 1], np.inf)
    assert fingerprint(u) == fingerprint(u.copy()) and fingerprint(u) != fingerprint(v)
