"""The coarse starts of the face registration: Kabsch on known point pairs."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from tmsbot.services.navigator.coarse import kabsch


def test_kabsch_recovers_a_rigid_transform():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(5, 3))
    R = Rotation.random(random_state=rng).as_matrix()
    T = kabsch(a, a @ R.T + [1.0, 2.0, 3.0])
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [1.0, 2.0, 3.0], atol=1e-12)
