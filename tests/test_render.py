"""Learning-curve plots (sarnet_jax/render.py)."""

from __future__ import annotations

import numpy as np
import pytest

from sarnet_jax import render


def test_curves_join_the_reported_points_across_nan_segments(tmp_path, monkeypatch):
    """Episode returns are NaN in segments where no episode ended; the curve
    must connect the reported points (an earlier version drew nothing)."""
    captured = {}
    real_save = render._save_figure

    def keep(plt, fig, path, title=""):
        captured["lines"] = [[(ln.get_xdata(), ln.get_ydata()) for ln in ax.get_lines()] for ax in fig.axes]
        return real_save(plt, fig, path, title)

    monkeypatch.setattr(render, "_save_figure", keep)
    rows = []
    for seg in range(1, 21):
        ret = [-100.0 + seg, -90.0 + seg] if seg % 5 == 0 else [np.nan, np.nan]
        rows.append(
            {
                "segment": seg,
                "env_steps[0]": 500 * seg,
                "env_steps[1]": 500 * seg,
                "return/agents[0]": ret[0],
                "return/agents[1]": ret[1],
                "loss/critic[0]": 1.0 / seg,
                "loss/critic[1]": 2.0 / seg,
            }
        )
    path = render.plot_curves(rows, ("return/agents", "loss/critic", "absent"), tmp_path / "c.png", title="t")
    assert path.stat().st_size > 0
    returns, losses = captured["lines"]
    assert len(returns) == 3 and len(losses) == 3  # two seeds and the mean per panel
    for x, y in returns:
        assert len(x) == 4 and np.all(np.isfinite(y))
        np.testing.assert_array_equal(x, [2500, 5000, 7500, 10000])
    np.testing.assert_allclose(returns[2][1], [-90.0, -85.0, -80.0, -75.0])  # the mean of the seeds
    assert all(len(x) == 20 for x, _ in losses)
    # with the host loop's wall clock, a second row of panels plots the same lines against it
    for r in rows:
        r["wall_s"] = 3.0 * r["segment"]
    render.plot_curves(rows, ("return/agents", "loss/critic"), tmp_path / "w.png")
    steps_ret, steps_loss, wall_ret, wall_loss = captured["lines"]
    np.testing.assert_array_equal(wall_ret[0][0], [15.0, 30.0, 45.0, 60.0])
    np.testing.assert_allclose(wall_ret[2][1], steps_ret[2][1])
    assert [len(x) for x, _ in wall_loss] == [20, 20, 20]


def test_gif_strip_puts_the_chosen_frames_side_by_side(tmp_path):
    frames = [np.full((4, 6, 3), 40 * i, np.uint8) for i in range(5)]
    gif = render.save_gif(frames, tmp_path / "e.gif")
    from PIL import Image

    strip = np.asarray(Image.open(render.gif_strip(gif, [0, 2, -1], tmp_path / "s.png")))
    assert strip.shape == (4, 18, 3)
    np.testing.assert_allclose(strip[:, 6:12].mean(), 80, atol=3)  # frame 2
    np.testing.assert_allclose(strip[:, 12:].mean(), 160, atol=3)  # the last frame
    with pytest.raises(ValueError, match="has 5 frames"):
        render.gif_strip(gif, [7], tmp_path / "t.png")


@pytest.mark.parametrize("max_steps", [0, -1, 2.5])
def test_render_episode_rejects_a_bad_max_steps(tmp_path, max_steps):
    with pytest.raises(ValueError, match="max_steps must be an int >= 1"):
        render.render_episode(None, None, None, tmp_path / "e.gif", max_steps=max_steps)
