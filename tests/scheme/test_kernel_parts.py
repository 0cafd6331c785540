"""The compiled step's named parts (``sfdia.scheme.kernel``): the flat entry point's parameters
are the groups' fields, in order; the threshold in force is an output of the step, the same in
batch and streaming, and includes the guard's widening."""

from __future__ import annotations

import inspect

import numpy as np

from sfdia.scheme import Scheme
from sfdia.scheme import kernel as KN
from sfdia.synthetic import synthetic_table


def test_the_flat_entry_point_takes_the_groups_fields_in_order():
    params = list(inspect.signature(KN.scheme_step_flat.py_func).parameters)
    assert params[:3] == ["s", "t", "first"]
    assert tuple(params[3:]) == KN.FLAT_FIELDS
    # one name, one array: no field appears in two groups
    assert len(set(KN.FLAT_FIELDS)) == len(KN.FLAT_FIELDS)
    grouped = list(inspect.signature(KN.scheme_step.py_func).parameters)
    assert grouped == ["s", "t", "first", "c", "nets", "st", "w", "o"]


def test_the_threshold_in_force_is_the_steps_and_includes_the_guards_widening(synth_model):
    """With guarded tracking (g = 3 on PRES) the step's threshold in force is T_slow × w, w the
    widening the step used (its own state S_WIDEN), from 3 at the start down as the correction
    learns; the batch trace and a streaming loop report the same numbers; the other sensors keep
    their constant T_slow."""
    data = synthetic_table(1800.0, 5.0, seed=43)
    st = synth_model.settings.with_(track_prior_s=300.0, confirm_s=10.0,
                                    sensors={"PRES": {"track_guard": 3.0}})
    S = data.array(synth_model.config.names)
    sc = Scheme(synth_model, st)
    tr = sc.run(S, data.t)
    i = synth_model.monitored.index("PRES")
    T = synth_model.thresholds.T_slow
    assert tr.T_slow_eff is not None and sc.threshold_varies
    eff = tr.T_slow_eff[:, i]
    assert eff[0] == T[i] * 3.0  # nothing learned yet: the full guard
    assert eff[-1] < eff[0] and np.all(eff >= T[i] - 1e-12) and np.all(eff <= 3.0 * T[i] + 1e-9)
    np.testing.assert_array_equal(np.delete(tr.T_slow_eff, i, axis=1),
                                  np.broadcast_to(np.delete(T, i), (len(S), len(T) - 1)))
    # the last sample's widening, read from the scheme's state
    assert eff[-1] == T[i] * sc._fstate[KN.S_WIDEN, i]
    # streaming: the same thresholds, sample by sample
    b = Scheme(synth_model, st)
    rows = np.array([b.step(S[r], data.t[r])[1].T_slow_eff for r in range(len(S))])
    np.testing.assert_array_equal(rows, tr.T_slow_eff)
    # and without a guard, schedule or allowance the trace keeps none (the constant T_slow)
    assert Scheme(synth_model).run(S[:200], data.t[:200]).T_slow_eff is None
