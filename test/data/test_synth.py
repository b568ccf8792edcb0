"""The synthetic world: deterministic, photometrically consistent, presets that do what they say."""
import numpy as np
import pytest

from sginit_ros.data.kitti_writer import decode_depth_png, encode_depth_png
from sginit_ros.data.synth import PRESETS, SyntheticSequence, get_preset
from sginit_ros.data.synthetic import SyntheticSource
from sginit_ros.eval.photometric import perturbation, warp_error

SMALL = (96, 320)


def test_deterministic_for_a_seed():
    a = SyntheticSequence("urban", frames=5, seed=3, size=SMALL).render(2)
    b = SyntheticSequence("urban", frames=5, seed=3, size=SMALL).render(2)
    c = SyntheticSequence("urban", frames=5, seed=4, size=SMALL).render(2)
    assert np.array_equal(a.image, b.image) and np.array_equal(a.depth, b.depth)
    assert not np.array_equal(a.image, c.image)


@pytest.mark.parametrize("cached_frames, kept", [(2, False), (None, True)])
def test_a_source_keeps_the_renders_it_is_told_to(cached_frames, kept):
    src = SyntheticSource("urban", frames=4, seed=3, size=(48, 160), cached_frames=cached_frames)
    first = src.rendered(0)
    assert [f.index for f in src] == [0, 1, 2, 3]
    assert (src.rendered(0) is first) == kept  # (rendered again only once it fell out of the cache)
    assert np.array_equal(src.rendered(0).image, first.image)


@pytest.mark.parametrize("preset", ["urban", "turns", "dynamic", "fast"])
def test_warp_with_ground_truth_reproduces_frame(preset):
    src = SyntheticSource(preset, frames=8, seed=11, size=SMALL, noise_sigma=0, exposure_change=0)
    i, j = 4, 5
    a, b = src.rendered(i), src.rendered(j)
    P = src.gt_poses
    good = warp_error(a.image, a.depth, b.image, b.depth, src.K, P[i], P[j], a.moving)
    rot = warp_error(a.image, a.depth, b.image, b.depth, src.K, P[i], P[j], a.moving, T_error=perturbation(0.5))
    shift = warp_error(a.image, a.depth, b.image, b.depth, src.K, P[i], P[j], a.moving,
                       T_error=perturbation(0.0, 0.05, (1, 0, 0)))
    assert good["valid_fraction"] > 0.2
    assert good["mean_abs_error"] < 1.5, good  # grey levels of 255, on static unoccluded pixels
    assert rot["mean_abs_error"] > 2.5 * good["mean_abs_error"], (good, rot)
    assert shift["mean_abs_error"] > 1.3 * good["mean_abs_error"], (good, shift)


def _speeds_and_yaw_rates(seq):
    P = seq.poses
    step = np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1)
    fwd = P[:, :3, 2]
    yaw = np.unwrap(np.arctan2(fwd[:, 0], fwd[:, 2]))
    return step * seq.fps, np.degrees(np.diff(yaw)) * seq.fps


def test_presets_motion():
    v, _ = _speeds_and_yaw_rates(SyntheticSequence("urban", frames=200, seed=1, size=SMALL))
    assert 7.5 <= v.min() and v.max() <= 12.5
    v, _ = _speeds_and_yaw_rates(SyntheticSequence("fast", frames=100, seed=1, size=SMALL))
    assert 2.0 <= v.min() / 10 and v.max() / 10 <= 3.0  # metres per frame at 10 Hz
    _, w = _speeds_and_yaw_rates(SyntheticSequence("turns", frames=120, seed=1, size=SMALL))
    assert np.abs(w[:10]).max() > 30.0, "the first turn must start within the first second"
    assert 40.0 < np.abs(w).max() <= 46.0


def test_turns_are_ninety_degrees():
    seq = SyntheticSequence("turns", frames=30, seed=2, size=SMALL)
    fwd = seq.poses[:, :3, 2]
    yaw = np.degrees(np.unwrap(np.arctan2(fwd[:, 0], fwd[:, 2])))
    assert abs(abs(yaw[25] - yaw[0]) - 90.0) < 2.0


def test_moving_objects_masked_only_in_dynamic():
    dyn = SyntheticSequence("dynamic", frames=10, seed=5, size=SMALL)
    assert dyn.has_moving_objects
    assert max(dyn.render(i).moving.mean() for i in (0, 5, 9)) > 0.05
    urban = SyntheticSequence("urban", frames=10, seed=5, size=SMALL)
    assert not urban.has_moving_objects and not urban.render(5).moving.any()


def test_lowtexture_has_less_texture():
    def grad_energy(preset):
        img = SyntheticSequence(preset, frames=3, seed=6, size=SMALL).render(1).image.astype(float).mean(-1)
        return np.abs(np.diff(img, axis=1)).mean()

    assert grad_energy("lowtexture") < 0.6 * grad_energy("urban")


def test_sky_has_no_depth_and_depth_is_plausible():
    f = SyntheticSequence("urban", frames=2, seed=7, size=SMALL).render(0)
    assert (f.depth == 0).any()  # sky at infinity
    valid = f.depth[f.depth > 0]
    assert valid.min() > 1.0 and valid.max() <= 256.0
    # The bottom rows see the road ~ camera height / tan(angle) ahead.
    assert np.median(f.depth[-1]) < 10.0


def test_kitti_depth_png_round_trip():
    d = np.array([[0.0, 1.0, 12.34], [80.0, np.nan, 300.0]], dtype=np.float32)
    back = decode_depth_png(encode_depth_png(d))
    assert back[0, 0] == 0 and back[1, 1] == 0  # no depth stays no depth
    assert abs(back[0, 2] - 12.34) <= 1 / 512 and back[1, 2] == pytest.approx(65535 / 256)


def test_unknown_preset_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown preset 'nope'.*urban"):
        get_preset("nope")
    assert set(PRESETS) == {"urban", "fast", "turns", "dynamic", "lowtexture"}


def test_exposure_and_noise_options_change_images():
    base = SyntheticSequence("urban", frames=30, seed=8, size=SMALL, noise_sigma=0, exposure_change=0)
    noisy = SyntheticSequence("urban", frames=30, seed=8, size=SMALL, noise_sigma=3, exposure_change=0)
    expo = SyntheticSequence("urban", frames=30, seed=8, size=SMALL, noise_sigma=0, exposure_change=0.3)
    a = base.render(15).image.astype(float)
    assert 2.0 < np.std(noisy.render(15).image - a) < 4.0
    assert abs(expo.render(15).image.mean() - a.mean()) > 2.0
