"""The detector's working copy: shrunk as one area resize would, at any factor."""

import cv2
import numpy as np
import pytest

from paddypilot.vision.detector import BILINEAR_MAX_SCALE, downsized
from paddypilot.vision.rows import scaled_px


@pytest.mark.parametrize(("size", "work"), [
    ((1280, 720), (480, 270)),   # halved, then bilinear 4/3
    ((1280, 960), (320, 240)),   # halved twice
    ((512, 512), (480, 480)),    # bilinear 16/15 alone
    ((1920, 1080), (640, 360)),  # halved, then bilinear 3/2
    ((2592, 1944), (640, 480)),  # halved twice, then bilinear 81/80
    ((1001, 701), (320, 224)),   # odd, never halved: area at 3.1
])
def test_a_linear_image_comes_out_sampled_at_the_pixel_centres_one_resize_uses(size, work):
    # Averaging and bilinear interpolation both keep a linear image linear, so the
    # working copy of I = 3x + 2y is exactly I at each output pixel's centre in input
    # pixels, (u + 0.5) s - 0.5: a half-pixel shift in either step would show here.
    (w, h), (ww, wh) = size, work
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    out = downsized(3 * x + 2 * y, ww, wh)
    assert out.shape == (wh, ww)
    v, u = np.mgrid[0:wh, 0:ww].astype(np.float64)
    expected = 3 * scaled_px(u, w / ww) + 2 * scaled_px(v, h / wh)
    # Away from the borders, where a resize replicates the edge pixel.
    inner = (slice(2, -2), slice(2, -2))
    np.testing.assert_allclose(out[inner], expected[inner], atol=0.02 * (w / ww + h / wh))


def test_noise_is_averaged_as_an_area_resize_averages_it():
    # Each output pixel averages the input under it: on white noise the copy's spread
    # shrinks as an area resize's does (bilinear alone at 1/2.67 would keep much more).
    rng = np.random.default_rng(7)
    noise = rng.normal(128, 40, (720, 1280, 3)).clip(0, 255).astype(np.uint8)
    ours = downsized(noise, 480, 270).astype(np.float64)
    area = cv2.resize(noise, (480, 270), interpolation=cv2.INTER_AREA).astype(np.float64)
    linear = cv2.resize(noise, (480, 270), interpolation=cv2.INTER_LINEAR).astype(np.float64)
    assert abs(ours.mean() - noise.mean()) < 0.5
    assert ours.std() < 1.25 * area.std() < linear.std()


def test_a_fractional_factor_over_the_bilinear_limit_is_one_area_resize():
    # 512x512 to 320 (1.6): no whole factor fits, and bilinear taps would weigh the
    # pixels unevenly, so it is OpenCV's area resize itself.
    assert 512 / 320 > BILINEAR_MAX_SCALE
    img = np.random.default_rng(3).integers(0, 256, (512, 512, 3), dtype=np.uint8)
    np.testing.assert_array_equal(
        downsized(img, 320, 320), cv2.resize(img, (320, 320), interpolation=cv2.INTER_AREA))
