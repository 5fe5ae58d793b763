"""Returns and the REINFORCE loss against hand computations (deaths, exits, re-entries)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sarnet_jax.algos.reinforce.losses import discounted_returns, reinforce_loss


def _python_returns(r, em, done, gamma, lam):
    T, B, N = r.shape
    coop = np.zeros((T, B, N))
    ind = np.zeros((T, B, N))
    nxt_c = np.zeros((B, N))
    nxt_i = np.zeros((B, N))
    for t in reversed(range(T)):
        for b in range(B):
            for i in range(N):
                coop[t, b, i] = r[t, b, i] + gamma * nxt_c[b, i] * em[t, b]
                ind[t, b, i] = r[t, b, i] + gamma * nxt_i[b, i] * em[t, b] * (1 - done[t, b, i])
        nxt_c, nxt_i = coop[t], ind[t]
    return lam * coop.mean(-1, keepdims=True) + (1 - lam) * ind


def test_returns_hand_example():
    # One env, 2 slots, two episodes of 3 steps back to back.
    # Slot 0: alive steps 0-1, exits at step 1, re-enters at step 2.
    r = np.array([[-0.01, 0.0], [-0.02, -10.01], [0.0, -10.02], [-0.01, -0.01], [-0.02, -0.02], [-0.03, -0.03]])
    r = r[:, None, :]
    em = np.array([1, 1, 0, 1, 1, 0])[:, None]
    done = np.zeros_like(r)
    done[1, 0, 0] = 1.0
    R = np.asarray(discounted_returns(r, em, done, gamma=0.5, mean_ratio=0.0))
    # individual, slot 0: t=1 exit -> R1 = r1; R0 = r0 + 0.5*r1
    assert R[1, 0, 0] == pytest.approx(-0.02)
    assert R[0, 0, 0] == pytest.approx(-0.01 + 0.5 * -0.02)
    # the step after the exit belongs to the next car in this slot, cut at episode end
    assert R[2, 0, 0] == pytest.approx(0.0)
    # slot 1 never exits: R2 = r2 (episode end), R1 = r1 + .5 r2, R0 = r0 + .5 r1 + .25 r2
    assert R[0, 0, 1] == pytest.approx(0.0 + 0.5 * -10.01 + 0.25 * -10.02)
    # second episode does not leak into the first
    assert R[2, 0, 1] == pytest.approx(-10.02)
    assert R[3, 0, 1] == pytest.approx(-0.01 + 0.5 * -0.02 + 0.25 * -0.03)


@pytest.mark.parametrize("lam", [0.0, 1.0, 0.3])
def test_returns_random_against_loop(lam):
    rng = np.random.default_rng(0)
    T, B, N = 12, 3, 4
    r = rng.normal(size=(T, B, N))
    em = np.ones((T, B))
    em[3] = 0
    em[-1] = 0
    em[7, 1] = 0
    done = (rng.uniform(size=(T, B, N)) < 0.2).astype(float)
    got = np.asarray(discounted_returns(r, em, done, 0.96, lam))
    want = _python_returns(r, em, done, 0.96, lam)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_loss_value_and_gradient_tiny():
    # logp = log softmax(theta)[a]; V = w; check value and grad against hand algebra.
    logits = jnp.array([[[0.3, -0.2], [0.1, 0.4]]])  # [1, N=2 slots, A=2]
    a = jnp.array([0, 1])
    R = jnp.array([[[2.0, -1.0]]])
    mask = jnp.array([[[1.0, 0.0]]])

    def loss_fn(theta, w):
        lp = jax.nn.log_softmax(theta, -1)
        logp = jnp.take_along_axis(lp, a[:, None], -1)[:, 0][None, None]
        v = jnp.broadcast_to(w, (1, 1, 2))
        terms = reinforce_loss(logp, v, R, mask, jnp.zeros_like(v), 0.5, 0.0, 2.0)
        return terms.loss

    w = jnp.float32(0.5)
    theta = logits[0]
    val, (g_theta, g_w) = jax.value_and_grad(loss_fn, argnums=(0, 1))(theta, w)
    p0 = jax.nn.softmax(theta[0])
    adv = 2.0 - 0.5
    want = (-adv * np.log(p0[0]) + 0.5 * (0.5 - 2.0) ** 2) / 2.0
    assert float(val) == pytest.approx(float(want), rel=1e-6)
    # d/dtheta0 of -adv*log p0[a=0] = -adv*(onehot - p)
    want_g0 = -adv * (np.array([1.0, 0.0]) - np.asarray(p0)) / 2.0
    np.testing.assert_allclose(np.asarray(g_theta[0]), want_g0, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(g_theta[1]), 0.0)  # masked slot
    assert float(g_w) == pytest.approx(0.5 * 2 * (0.5 - 2.0) / 2.0, rel=1e-6)
