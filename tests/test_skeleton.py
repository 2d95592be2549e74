import numpy as np
import pytest

from cospeech import skeleton as sk
from cospeech.errors import UserError
from conftest import smooth_dirvec


def test_constants():
    assert sk.N_JOINTS == 43 and sk.N_BONES == 42 and sk.DIM == 126
    assert sk.PAIRS.shape == (42, 2) and sk.MEAN_DIR_VEC.shape == (126,)
    # every joint but the root has exactly one parent, parents come first
    assert sorted(sk.PAIRS[:, 1].tolist()) == list(range(1, 43))
    for b, (p, c) in enumerate(sk.PAIRS):
        assert p == 0 or p in sk.PAIRS[:b, 1]
    assert sk.BONE["left_shoulder", "left_elbow"] == 3
    assert sk.BONE["right_elbow", "right_wrist"] == 21


def test_positions_dirvec_round_trip():
    dv = smooth_dirvec(50)
    pos = sk.dirvec_to_positions(dv)
    assert pos.shape == (50, 43, 3)
    assert np.allclose(pos[:, 0], 0)
    # bones have the skeleton's lengths
    lengths = np.linalg.norm(pos[:, sk.PAIRS[:, 1]] - pos[:, sk.PAIRS[:, 0]], axis=-1)
    assert np.allclose(lengths, sk.LENGTHS[None], atol=1e-6)
    back = sk.positions_to_dirvec(pos)
    assert np.abs(back - dv).max() < 1e-5
    pos2 = sk.dirvec_to_positions(back)
    assert np.abs(pos2 - pos).max() < 1e-5


def test_dirvec_to_positions_renormalises():
    dv = smooth_dirvec(5)
    a = sk.dirvec_to_positions(dv)
    b = sk.dirvec_to_positions(dv * 3.0)
    assert np.allclose(a, b)


def test_normalize_denormalize():
    dv = smooth_dirvec(10)
    x = sk.normalize(dv)
    assert np.allclose(x + sk.MEAN_DIR_VEC, dv, atol=1e-6)
    assert np.allclose(sk.denormalize(x), dv, atol=1e-6)


def test_bad_shapes():
    with pytest.raises(UserError):
        sk.positions_to_dirvec(np.zeros((3, 42, 3)))
    with pytest.raises(UserError):
        sk.dirvec_to_positions(np.zeros((3, 125)))
    with pytest.raises(UserError, match="zero-length"):
        sk.positions_to_dirvec(np.zeros((2, 43, 3)))


def test_mean_pose_is_ted_frame():
    frame = sk.check_ted_frame(sk.MEAN_DIR_VEC[None])
    assert frame.right_handed
    assert frame.left[0] > 0.9 and frame.up[1] < -0.9 and frame.forward[2] < -0.9
    # rotation maps the data's own axes to TED: identity here (within tolerance)
    assert np.allclose(frame.rotation, np.eye(3), atol=0.15)


def test_frame_check_detects_mirror_and_axes():
    pos = sk.dirvec_to_positions(smooth_dirvec(20))
    mirrored = pos * np.array([-1.0, 1, 1])  # left-handed copy
    with pytest.raises(UserError, match="mirrored"):
        sk.check_ted_frame(sk.positions_to_dirvec(mirrored))
    # y-up data (a common mocap convention) is caught, and the frame says how to fix it
    yup = pos * np.array([1.0, -1, -1])  # rotation by 180° about x
    with pytest.raises(UserError, match="not in the TED frame"):
        sk.check_ted_frame(sk.positions_to_dirvec(yup))
    f = sk.frame_of_positions(yup)
    fixed = yup @ f.rotation.T
    sk.check_ted_frame(sk.positions_to_dirvec(fixed))


def test_body_frame_swapped_sides():
    pos = sk.dirvec_to_positions(sk.MEAN_DIR_VEC[None])[0]
    f = sk.body_frame(left_shoulder=pos[3], right_shoulder=pos[2], neck=pos[1], spine=pos[0],
                      nose=pos[38])
    assert not f.right_handed
