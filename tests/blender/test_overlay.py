"""Knee-error overlay: colours, plot geometry, no handlers in background, offscreen drawing (bpy 5.3)."""
from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from addon.blender import overlay  # noqa: E402

W, H = 240, 140


def test_error_colors_green_to_red():
    c = overlay.error_colors(np.array([0.0, 0.1, 0.2, 0.5]), 0.1)
    assert np.allclose(c[0], overlay.GREEN) and np.allclose(c[1], overlay.YELLOW)
    assert np.allclose(c[2], overlay.RED) and np.allclose(c[3], overlay.RED)


def test_envelope_keeps_peaks():
    v = np.zeros(100_000)
    v[51_234] = 0.7
    env = overlay.envelope(v, 300)
    assert len(env) == 300 and env.max() == pytest.approx(0.7)
    assert len(overlay.envelope(v[:10], 300)) == 10


def test_no_draw_handlers_in_background(registered):
    assert bpy.app.background
    assert overlay.enable() is False and not overlay.is_enabled()
    bpy.context.window_manager.sparsepose_overlay = True
    assert not overlay.is_enabled()
    bpy.context.window_manager.sparsepose_overlay = False
    overlay.disable()  # no-op


@pytest.fixture(scope="module")
def offscreen():
    if bpy.app.version < (5, 3, 0):
        pytest.skip(f"the gpu module cannot draw in background mode before bpy 5.3 (this is {bpy.app.version_string})")
    import gpu

    gpu.init()
    return gpu.types.GPUOffScreen(W, H)


def render(offscreen, draw) -> np.ndarray:
    import gpu
    from mathutils import Matrix

    with offscreen.bind():
        fb = gpu.state.active_framebuffer_get()
        fb.clear(color=(0.0, 0.0, 0.0, 1.0))
        with gpu.matrix.push_pop(), gpu.matrix.push_pop_projection():
            gpu.matrix.load_identity()
            gpu.matrix.load_projection_matrix(
                Matrix(((2 / W, 0, 0, -1), (0, 2 / H, 0, -1), (0, 0, 1, 0), (0, 0, 0, 1))))
            draw()
        buf = fb.read_color(0, 0, W, H, 4, 0, "UBYTE")
    return np.array(buf.to_list(), dtype=np.uint8).reshape(H, W, 4)


def test_readout_draws_plot_threshold_and_cursor(offscreen):
    errors = np.abs(np.sin(np.linspace(0, 12, 5000)))[:, None] * np.array([0.08, 0.16])
    blank = render(offscreen, lambda: None)
    rect = (10, 10, 220, 120)
    img = render(offscreen, lambda: overlay.draw_readout(rect, errors, 2500, 0.1))
    assert not blank[..., :3].any()
    inside = img[12:128, 12:228, :3].astype(int)
    assert (inside.sum(-1) > 0).mean() > 0.9  # the panel background covers the rect
    assert not img[135:, :, :3].any() and not img[:, 235:, :3].any()  # nothing outside it
    # Plot lines: the left knee in blue, the right one in orange.
    assert ((inside[..., 2] > 200) & (inside[..., 0] < 150)).sum() > 100
    assert ((inside[..., 0] > 200) & (inside[..., 1] > 100) & (inside[..., 2] < 120)).sum() > 100
    # The cursor (white, vertical) sits at the take's middle.
    white = (img[..., :3] > 180).all(-1)
    cols = np.flatnonzero(white[20:100].sum(0) > 40)
    assert len(cols) and abs(cols.mean() - (16 + 208 * 2500 / 4999)) < 4
    moved = render(offscreen, lambda: overlay.draw_readout(rect, errors, 100, 0.1))
    assert not np.array_equal(moved, img)


def test_knee_lines_coloured_by_error(offscreen):
    est = np.array([[40.0, 20.0, 0.0], [200.0, 20.0, 0.0]])
    ref = np.array([[40.0, 120.0, 0.0], [200.0, 120.0, 0.0]])
    img = render(offscreen, lambda: overlay.draw_knee_lines(est, ref, np.array([0.0, 0.3]), 0.1))
    left, right = img[70, 38:43, :3].max(0), img[70, 198:203, :3].max(0)
    assert left[1] > 180 and left[0] < 100  # green: no error
    assert right[0] > 180 and right[1] < 100  # red: three times the threshold
    assert not img[70, 100:140, :3].any()
