"""camera_info's calibration: what is refused, and undistortion that returns a distorted
camera's images to the pinhole camera with the same K."""
import cv2
import numpy as np
import pytest

from sginit_ros.data.calibration import DISTORTION_MODELS, parse_calibration
from sginit_ros.data.frame import DataError
from sginit_ros.data.synth.distortion import undistorted_pixels
from sginit_ros.data.synthetic import SyntheticSource

K = [200.0, 0.0, 160.0, 0.0, 200.0, 48.0, 0.0, 0.0, 1.0]
PLUMB_BOB = [-0.25, 0.08, 0.001, -0.001, 0.0]  # KITTI-like barrel distortion


def distort(image: np.ndarray, K: np.ndarray, model: str, D) -> np.ndarray:
    """What a camera with this distortion sees of a pinhole image with the same K: each
    distorted pixel samples the pinhole image where its undistorted ray lands."""
    xy = undistorted_pixels(K, model, D, image.shape[:2]).astype(np.float32)
    return cv2.remap(image, xy[..., 0], xy[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


@pytest.mark.parametrize("model, D", [("plumb_bob", PLUMB_BOB),
                                      ("rational_polynomial", PLUMB_BOB + [0.01, 0.0, 0.0]),
                                      ("equidistant", [0.05, -0.01, 0.0, 0.0])])
def test_undistortion_recovers_the_pinhole_image(model, D):
    image = SyntheticSource("urban", frames=1, seed=4, size=(96, 320))[0].image
    cal = parse_calibration(K, D, model, 96, 320)
    assert cal.distorted and len(cal.D) == DISTORTION_MODELS[model]
    Km = np.array(K).reshape(3, 3)
    restored = cal.undistort(distort(image, Km, model, D))
    inner = (slice(12, -12), slice(40, -40))  # (the rim leaves the distorted view)
    err = np.abs(restored.astype(float) - image.astype(float))[inner].mean()
    untouched = np.abs(distort(image, Km, model, D).astype(float) - image.astype(float))[inner].mean()
    assert err < 0.35 * untouched, (err, untouched)
    assert cal.undistort(image) is not image and cal._maps  # remap tables built once and kept
    assert len(cal._maps) == 1 and cal.undistort(image).shape == image.shape


def test_pinhole_and_rectified_cameras_pass_unchanged():
    image = np.zeros((96, 320), np.uint8)
    for model, D in (("", []), ("plumb_bob", [0.0] * 5), ("", [0.0] * 5), ("rational_polynomial", [])):
        cal = parse_calibration(K, D, model, 96, 320)
        assert not cal.distorted and cal.undistort(image) is image
    cal = parse_calibration(K, [], "", 96, 320)
    assert np.allclose(cal.K_at((192, 640))[0], [400.5 - 0.5 + 0.0, 0.0, 320.5])  # binning scales K


@pytest.mark.parametrize("k, d, model, size, reason", [
    (K, [], "", (0, 0), "size 0x0 is zero"),
    ([float("nan")] + K[1:], [], "", (96, 320), "invalid camera matrix"),
    ([0.0] + K[1:], [], "", (96, 320), "invalid camera matrix"),
    (K[:6], [], "", (96, 320), "needs 9 numbers"),
    (K, [0.1, float("inf"), 0, 0, 0], "plumb_bob", (96, 320), "not finite"),
    (K, [0.1, 0, 0, 0, 0], "mystery_model", (96, 320), "cannot be applied"),
    (K, [0.1, 0, 0, 0, 0], "", (96, 320), "cannot be applied"),
    (K, [], "mystery_model", (96, 320), "unknown distortion model"),
    (K, [0.1, 0, 0, 0, 0, 0.2], "plumb_bob", (96, 320), "takes 5 coefficients"),
])
def test_calibrations_that_cannot_be_used_are_refused(k, d, model, size, reason):
    with pytest.raises(DataError, match=reason):
        parse_calibration(k, d, model, *size)
