"""The point history of every body (contactdamage.damage_state): no DOLFINx needed."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from contactdamage import mazars
from contactdamage.damage_state import DamageState

CONCRETE = mazars.MazarsParameters(E=30e9, nu=0.2, kappa0=1e-4, A_t=1.0, B_t=1e4, A_c=1.2,
                                   B_c=1.5e3, D_max=0.99)
WEAK = mazars.MazarsParameters(E=30e9, nu=0.2, kappa0=5e-5, A_t=1.0, B_t=1e4, A_c=1.2,
                               B_c=1.5e3, D_max=0.9)


def _two_bodies():
    """Six plane-strain points: 0-2 concrete, 3-5 a weaker body, interleaved."""
    return [SimpleNamespace(name="a", params=CONCRETE, points=np.array([0, 2, 4])),
            SimpleNamespace(name="b", params=WEAK, points=np.array([1, 3, 5]))]


def _strains(scale: float) -> np.ndarray:
    rng = np.random.default_rng(3)
    eps = rng.normal(size=(6, 2, 2)) * scale
    return 0.5 * (eps + eps.transpose(0, 2, 1))


def test_each_body_starts_at_its_own_threshold_and_cap():
    state = DamageState(_two_bodies(), 6, "plane_strain")
    assert np.array_equal(state.committed.kappa, [1e-4, 5e-5] * 3)
    assert np.array_equal(state.cap, [0.99, 0.9] * 3)
    assert state.cycling is None and state.G is None  # the staggered scheme needs neither


def test_update_is_the_point_law_of_each_body_and_commit_restore_keep_the_history():
    state = DamageState(_two_bodies(), 6, "plane_strain")
    eps = _strains(3e-4)
    eps_eq = state.measure(eps)
    change = state.update()
    for b in _two_bodies():
        eps3 = mazars.full_strain(eps[b.points], 0.2, "plane_strain")
        assert np.array_equal(eps_eq[b.points], mazars.equivalent_strain(eps3))
        expected = mazars.update(eps3, mazars.MazarsState.initial(3, b.params), b.params)
        assert np.array_equal(state.trial.D[b.points], expected.D)
    assert change == pytest.approx(state.trial.D.max()) and change > 0.1
    assert not state.committed.D.any()  # only commit moves the history
    trial = state.trial.copy()
    state.restore()
    assert not state.trial.D.any()
    state.measure(eps)
    state.update()
    state.commit()
    assert np.array_equal(state.committed.D, trial.D)
    # Unloading along the same strain keeps the damage (to rounding: the weights are
    # recomputed from the smaller strain).
    state.measure(0.1 * eps)
    assert state.update() < 1e-15 and state.trial.D == pytest.approx(trial.D, abs=1e-15)


def test_newton_tangents_are_the_point_laws_and_vanish_at_held_points():
    bodies = _two_bodies()
    state = DamageState(bodies, 6, "plane_strain", tangents="local", kink_tolerance=1e-3)
    eps = _strains(3e-4)
    state.measure(eps)
    state.update()
    for b in bodies:
        expected = mazars.damage_tangent(eps[b.points], mazars.MazarsState.initial(3, b.params),
                                         b.params, "plane_strain")
        assert np.array_equal(state.G[b.points], expected)
    assert np.abs(state.G).max() > 0
    # A point held at a kink, within kink_tolerance of its law: D fixed, no tangent.
    held = state.trial.D[2] - 5e-4
    state.cycling.held[2] = True
    state.cycling.value[2] = held
    state.measure(eps)
    state.update()
    assert state.trial.D[2] == held and not state.G[2].any() and state.G[0].any()
    state.begin_step()
    assert not state.cycling.held.any()


def test_driven_tangents_of_the_monolithic_newton():
    bodies = _two_bodies()
    state = DamageState(bodies, 6, "plane_strain", tangents="driven")
    eps = _strains(3e-4)
    driving = 1.2 * state.measure(eps)
    state.update(driving)
    for b in bodies:
        history = mazars.MazarsState.initial(3, b.params)
        G, H = mazars.driven_damage_tangents(eps[b.points], history, b.params, "plane_strain",
                                             driving[b.points])
        assert np.array_equal(state.G[b.points], G) and np.array_equal(state.H[b.points], H)
        assert np.array_equal(state.N[b.points], mazars.equivalent_strain_tangent(
            eps[b.points], 0.2, "plane_strain"))
    with pytest.raises(ValueError, match="tangents must be one of"):
        DamageState(bodies, 6, "plane_strain", tangents="secant")


def test_an_elastic_body_never_damages_and_its_neighbour_still_does():
    """``elastic = true`` (scene.ElasticParameters): its points keep D = 0, kappa0 and no
    tangent, even under the absurd strains of a diverging Newton iterate (1e12 here, past
    its threshold of 1e10), and get no update; the concrete body beside it damages as the
    point law says."""
    from contactdamage.scene import ElasticParameters

    elastic = ElasticParameters.of(30e9, 0.2)
    bodies = [SimpleNamespace(name="a", params=CONCRETE, points=np.array([0, 2, 4])),
              SimpleNamespace(name="b", params=elastic, points=np.array([1, 3, 5]))]
    state = DamageState(bodies, 6, "plane_strain", tangents="local")
    eps = _strains(3e-4)
    eps[[1, 3, 5]] *= 1e16
    state.measure(eps)
    state.update()
    assert not state.trial.D[[1, 3, 5]].any() and not state.G[[1, 3, 5]].any()
    assert np.array_equal(state.trial.kappa[[1, 3, 5]], [elastic.kappa0] * 3)
    eps3 = mazars.full_strain(eps[[0, 2, 4]], 0.2, "plane_strain")
    expected = mazars.update(eps3, mazars.MazarsState.initial(3, CONCRETE), CONCRETE)
    assert np.array_equal(state.trial.D[[0, 2, 4]], expected.D) and expected.D.max() > 0.1
