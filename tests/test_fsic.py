"""The finite-state impedance controller (hpcjax.control.fsic), rule by rule: the four phase
transitions with their thresholds, the phase staying put when no rule fires, the running
average of the knee rate, and the spring-damper command of each phase. Source: the task's
reference (shared/reference/README.md, "FS-IC"): per knee, q the angle, qd its rate, u a
running average u <- (u + qd)/2 every control tick, F a foot's vertical contact force:
  STF -> STE: q < -5 deg, qd >= -0.08 rad/s, u >= -0.08, and the other foot's F is exactly 0
  STE -> SWF: the other foot's F > 0.5 N
  SWF -> SWE: q < -10 deg, qd >= -0.08, u >= -0.08
  SWE -> STF: own foot F > 0.5 N (heel strike)
Pure functions on hand-made inputs; nothing walks."""
import math

import jax
import numpy as np
import pytest

from hpcjax.control import fsic

RULES = fsic.Rules()
DEG = math.radians(1.0)
STILL = 0.0  # a knee rate that passes the rate rules


def tick(phase, q=0.0, qd=STILL, avg=STILL, own=0.0, other=0.0, rules=RULES):
    """One control tick from `phase` with rate average `avg`: (next phase, next average)."""
    s = fsic.KneeState(phase=np.int32(phase), rate_avg=np.float64(avg))
    out = fsic.next_phase(rules, s, np.float64(q), np.float64(qd), np.float64(own), np.float64(other))
    return int(out.phase), float(out.rate_avg)


def test_thresholds_are_the_references():
    assert RULES.stf_angle == pytest.approx(-5.0 * DEG) and RULES.swf_angle == pytest.approx(-10.0 * DEG)
    assert RULES.rate == -0.08 and RULES.load == 0.5
    assert fsic.PHASES == ("STF", "STE", "SWF", "SWE") and (fsic.STF, fsic.STE, fsic.SWF, fsic.SWE) == (0, 1, 2, 3)


def test_stf_to_ste_needs_flexion_a_settled_rate_and_the_other_foot_off():
    """STF -> STE: q < -5 deg (strictly), qd >= -0.08 and u >= -0.08 (at the bound passes),
    the other foot's load exactly 0 (any load, however small, holds the phase)."""
    q = -5.0 * DEG - 1e-6
    assert tick(fsic.STF, q=q)[0] == fsic.STE
    assert tick(fsic.STF, q=q, qd=-0.08, avg=-0.08)[0] == fsic.STE  # the rate bounds are inclusive
    assert tick(fsic.STF, q=-5.0 * DEG)[0] == fsic.STF  # the angle bound is strict
    assert tick(fsic.STF, q=-4.0 * DEG)[0] == fsic.STF
    assert tick(fsic.STF, q=q, qd=-0.081)[0] == fsic.STF  # still flexing
    assert tick(fsic.STF, q=q, avg=-0.081)[0] == fsic.STF  # the average not yet settled
    assert tick(fsic.STF, q=q, other=1e-9)[0] == fsic.STF  # the other foot still touches
    assert tick(fsic.STF, q=q, own=100.0)[0] == fsic.STE  # own load plays no part


def test_ste_to_swf_when_the_other_leg_takes_more_than_half_a_newton():
    """STE -> SWF: the other foot's load > 0.5 N (strictly); angle, rate and own load play no part."""
    assert tick(fsic.STE, other=0.51)[0] == fsic.SWF
    assert tick(fsic.STE, other=0.5)[0] == fsic.STE
    assert tick(fsic.STE, other=0.51, q=0.5, qd=-3.0, avg=-3.0)[0] == fsic.SWF
    assert tick(fsic.STE, own=100.0, q=-1.0)[0] == fsic.STE


def test_swf_to_swe_needs_ten_degrees_of_flexion_and_a_settled_rate():
    """SWF -> SWE: q < -10 deg (strictly), qd >= -0.08 and u >= -0.08; loads play no part."""
    q = -10.0 * DEG - 1e-6
    assert tick(fsic.SWF, q=q)[0] == fsic.SWE
    assert tick(fsic.SWF, q=q, qd=-0.08, avg=-0.08)[0] == fsic.SWE
    assert tick(fsic.SWF, q=-10.0 * DEG)[0] == fsic.SWF
    assert tick(fsic.SWF, q=-7.0 * DEG)[0] == fsic.SWF  # past STF's -5 deg is not enough
    assert tick(fsic.SWF, q=q, qd=-0.5)[0] == fsic.SWF
    assert tick(fsic.SWF, q=q, avg=-0.5)[0] == fsic.SWF
    assert tick(fsic.SWF, q=q, own=100.0, other=100.0)[0] == fsic.SWE


def test_swe_to_stf_at_heel_strike():
    """SWE -> STF (the cycle wraps): own foot load > 0.5 N (strictly); the other foot's plays no part."""
    assert tick(fsic.SWE, own=0.51)[0] == fsic.STF
    assert tick(fsic.SWE, own=0.5)[0] == fsic.SWE
    assert tick(fsic.SWE, other=100.0, q=-1.0)[0] == fsic.SWE


def test_no_rule_fires_the_phase_stays_and_one_tick_moves_at_most_one_phase():
    """With every signal set to fire every rule, each phase still moves on by exactly one."""
    for p in range(4):
        assert tick(p, q=1.0, qd=-1.0, avg=-1.0, own=0.0, other=0.0)[0] == p  # nothing fires
    for p in range(4):
        fired = tick(p, q=-1.0, own=1.0, other=1.0 if p != fsic.STF else 0.0)[0]
        assert fired == (p + 1) % 4


def test_the_rate_average_is_updated_after_the_check():
    """u <- (u + qd)/2 every tick; the rule reads u up to the last tick, so a knee that has just
    stopped flexing (qd = 0, last average -0.1) waits one tick even though its new average
    (-0.05) already passes."""
    q = -6.0 * DEG
    phase, avg = tick(fsic.STF, q=q, qd=0.0, avg=-0.1)
    assert phase == fsic.STF and avg == pytest.approx(-0.05)
    assert tick(fsic.STF, q=q, qd=0.0, avg=avg)[0] == fsic.STE
    assert tick(fsic.STE, qd=0.3, avg=0.1)[1] == pytest.approx(0.2)  # averaged in every phase


def test_next_phase_vmaps_over_knees():
    """Both knees step at once (the simulator vmaps the machine over [left, right])."""
    s = fsic.KneeState(phase=np.array([fsic.SWE, fsic.STE], np.int32), rate_avg=np.zeros(2))
    loads = np.array([1.0, 0.0])  # [left, right] feet: the left foot lands
    out = jax.vmap(lambda st, own, other: fsic.next_phase(RULES, st, 0.0, 0.0, own, other))(s, loads, loads[::-1])
    np.testing.assert_array_equal(out.phase, [fsic.STF, fsic.SWF])  # left heel strike; right's other leg loaded


@pytest.mark.parametrize("phase", range(4))
def test_command_is_the_active_phases_spring_damper(phase):
    """c = K (q - theta_e) + B qd with the (K, B, theta_e) of the active phase (impedance (12,):
    (K, B, theta_e) for STF, STE, SWF, SWE); the knee receives -gear * c."""
    imp = np.arange(1.0, 13.0) * np.array([1.0, 0.1, -0.01] * 4)
    q, qd = -0.3, 0.7
    K, B, th = imp[3 * phase: 3 * phase + 3]
    np.testing.assert_allclose(float(fsic.command(imp, phase, q, qd)), K * (q - th) + B * qd, rtol=1e-15)
    assert float(fsic.command(imp, phase, th, 0.0)) == 0.0  # at equilibrium and at rest: no torque
    np.testing.assert_allclose(float(fsic.command(fsic.TARGET, phase, q, 0.0)),
                               fsic.TARGET[3 * phase] * (q - fsic.TARGET[3 * phase + 2]), rtol=1e-15)


def test_target_impedance_is_the_references():
    np.testing.assert_array_equal(fsic.TARGET.reshape(4, 3), [[2.2, 0.11, -0.295], [0.18, 0.1008, -0.0925],
                                                              [0.04, 0.0052, -1.04], [0.0553, 0.0058, -0.2398]])
    assert fsic.COLUMNS[:3] == ("STF_K", "STF_B", "STF_theta_e") and len(fsic.COLUMNS) == 12


def test_impedances_the_controller_cannot_run_are_refused():
    """Before anything is traced: 12 values, finite, K and B >= 0 (theta_e may be negative)."""
    np.testing.assert_array_equal(fsic.validate_impedance(fsic.TARGET), fsic.TARGET)
    with pytest.raises(ValueError, match="expected 12 values"):
        fsic.validate_impedance(np.ones(11))
    with pytest.raises(ValueError, match="NaN or infinite"):
        fsic.validate_impedance(np.where(np.arange(12) == 4, np.nan, fsic.TARGET))
    with pytest.raises(ValueError, match="negative: STE_B"):
        fsic.validate_impedance(np.where(np.arange(12) == 4, -0.1, fsic.TARGET))
