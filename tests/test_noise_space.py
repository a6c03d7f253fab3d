"""The noise-driven turbulence (coaxjax/noise_space.py, turbulence.noise_driven): fed the normals
the key-driven model draws, it gives the same winds and the same closed-loop metrics bit for bit
(the same filter matrices and the same float operations on the same inputs, so equality is exact,
not approximate)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coaxjax import controllers as ctl
from coaxjax.config import load_scenario
from coaxjax.gusts import make_gust, turbulence
from coaxjax.noise_space import (
    gust_noise_shape,
    gust_normals,
    make_noise_driven_gust,
    n_gust_blocks,
)
from coaxjax.rollout import make_batch_rollout, make_rollout, realisation_keys
from coaxjax.validation import ConfigError


@pytest.mark.parametrize("name", ["dryden", "von_karman"])
@pytest.mark.parametrize("stationary", [True, False])
def test_noise_driven_winds_equal_key_driven(name, stationary):
    opts = dict(dt=0.01, mean_wind=(5.0, 1.0, 0.0), stationary_start=stationary)
    keyed, driven = make_gust(name, **opts), turbulence.noise_driven(name, **opts)
    keys = realisation_keys(1, 0, np.arange(3))
    n, steps = turbulence.noise_size(name), 50
    xi = jax.vmap(lambda k: turbulence.key_normals(k, steps, n))(keys)
    assert xi.shape == (3, steps + 1, n)

    def run(model, inputs):  # lane-minor, as the rollout holds it
        s = jax.vmap(model.init, in_axes=(0, None), out_axes=-1)(inputs, 1.3)
        return jax.lax.scan(lambda c, _: model.step(c)[::-1], s, None, length=steps)[1]

    np.testing.assert_array_equal(run(driven, xi), run(keyed, keys))
    # one realisation (no lane axis) too, against the key-driven one-realisation form (a
    # matrix-vector product rounds differently from the lanes' matrix-matrix one)
    one = lambda model, inp: jax.lax.scan(  # noqa: E731
        lambda c, _: model.step(c)[::-1], model.init(inp, 1.3), None, length=steps
    )[1]
    np.testing.assert_array_equal(one(driven, xi[0]), one(keyed, keys[0]))
    # the normals are N(0, 1): a wrong row (e.g. x_0's reused) would also pass the equality
    # above only by accident; here the rows differ from one another
    assert not np.array_equal(xi[0, 0], xi[0, 1])


@pytest.fixture(scope="module")
def scenario():
    # the paper scenario (Dryden, light MIL wind), shortened: 0.1 s burn-in, 0.5 s flight
    return load_scenario("paper").replace(duration=0.5, burn_in=0.1)


def test_shape_and_normals_of_a_scenario(scenario):
    shape = gust_noise_shape(scenario)
    assert shape == (n_gust_blocks(scenario) + 1, 5)
    blocks = (scenario.burn_in + scenario.duration) / scenario.gust_dt
    assert shape[0] == round(blocks) + 1
    xi = gust_normals(scenario, realisation_keys(0, 0, np.arange(4)))
    assert xi.shape == (4, *shape) and xi.dtype == jnp.float32
    with pytest.raises(ConfigError, match="noise space"):
        gust_noise_shape(scenario.with_gust("one_minus_cosine"))


def test_rollout_with_sweep_normals_reproduces_the_sweep():
    """On the realistic loop (whose sensor noise stays keyed): the same keys and the normals they
    draw give the sweep's metrics bit for bit; other normals change them."""
    sc = load_scenario("paper_realistic").replace(duration=0.3, burn_in=0.1)
    keys = realisation_keys(2, 0, np.arange(8))
    gains = ctl.default_gains("pd")
    xi = gust_normals(sc, keys)
    ref = jax.jit(make_batch_rollout(sc, "pd"))(gains, keys, 1.0)
    driven = jax.jit(make_batch_rollout(sc, "pd", gust_model=make_noise_driven_gust(sc)))
    got = driven(gains, keys, 1.0, None, xi)
    for f in ("l2_error_roll", "l2_effort_pitch", "rms_position_error", "max_position_error"):
        np.testing.assert_array_equal(getattr(got, f), getattr(ref, f), err_msg=f)
    other = driven(gains, keys, 1.0, None, jnp.roll(xi, 1, axis=0))
    assert not np.array_equal(other.l2_error_roll, ref.l2_error_roll)
    # one lane through make_rollout
    one = jax.jit(make_rollout(sc, "pd", gust_model=make_noise_driven_gust(sc)))
    out = one(gains, keys[3], 1.0, None, xi[3])
    np.testing.assert_allclose(out.metrics.l2_error_roll, ref.l2_error_roll[3], rtol=1e-5)
