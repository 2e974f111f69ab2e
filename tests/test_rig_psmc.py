"""PSMC trap control: the discrete law, a 100 µm step, the speed bound."""

import numpy as np
import pytest

from oet_gym.rig.psmc import PSMC, PSMCGains

T = 1.0 / 30.0


def test_first_step_matches_the_hand_computed_law():
    g = PSMCGains(kp=3.0, ki=0.3, kd=0.05, h=0.5)
    c = PSMC(T, [1e9], g)
    c.reset(np.zeros((1, 2)))
    tau = c.update(np.array([[2.0, 0.0]]), np.zeros((1, 2)))
    # σ = d(1 + H/T); τ* = K_c·σ/(H + T) = K_c·d/T (no past error, no integral)
    kc = g.kd + g.kp * T + g.ki * T * T
    assert tau[0, 0] == pytest.approx(kc * 2.0 / T)
    assert tau[0, 1] == 0.0


def test_output_is_the_pid_coupling_of_the_proxy_error_every_step():
    g = PSMCGains()
    c = PSMC(T, [20.0], g)
    p = np.zeros((1, 2))
    c.reset(p)
    e_prev = np.zeros((1, 2))
    for k in range(120):
        pd = np.array([[50.0 * min(1.0, k / 30.0), 10.0]])
        tau = c.update(pd, p)
        # τ_k = K_p·e_k + K_i·s_k + K_d·(e_k − e_{k−1})/T, saturated or not
        pid = g.kp * c.e + g.ki * c.s + g.kd * (c.e - e_prev) / T
        np.testing.assert_allclose(tau, pid, atol=1e-9)
        e_prev = c.e.copy()
        p = p + T * tau


def test_saturated_output_lies_on_the_bound_and_points_at_the_target():
    c = PSMC(T, [25.0, 40.0])
    c.reset(np.zeros((2, 2)))
    tau = c.update(np.array([[100.0, 100.0], [-300.0, 0.0]]), np.zeros((2, 2)))
    np.testing.assert_allclose(np.hypot(*tau.T), [25.0, 40.0])
    np.testing.assert_allclose(tau[0] / 25.0, [2**-0.5, 2**-0.5])
    np.testing.assert_allclose(tau[1] / 40.0, [-1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("direction", [(1.0, 0.0), (0.6, -0.8)])
def test_100um_step_reaches_target_without_overshoot_and_within_the_speed_bound(direction):
    bound = 31.0
    c = PSMC(T, [bound])
    p = np.zeros((1, 2))
    c.reset(p)
    u = np.array(direction)
    target = 100.0 * u[None]
    along, speeds = [], []
    for _ in range(int(8.0 / T)):
        tau = c.update(target, p)
        speeds.append(float(np.hypot(*tau[0])))
        p = p + T * tau
        along.append(float(p[0] @ u))
    assert max(speeds) <= bound + 1e-9
    assert max(along) <= 100.0 + 1.0  # overshoot beyond 1 µm fails
    assert abs(along[-1] - 100.0) < 0.5
    # it travels at the bound while far away (100 µm at 31 µm/s ≈ 3.2 s)
    assert np.hypot(*(p - target)[0]) < 0.5
    assert np.mean(np.array(speeds[:60]) > bound - 1e-6) > 0.9


def test_hold_restarts_points_at_rest():
    c = PSMC(T, [30.0, 30.0])
    p = np.zeros((2, 2))
    c.reset(p)
    c.update(np.array([[10.0, 0.0], [10.0, 0.0]]), p)
    which = np.array([True, False])
    c.hold(which, p, p)
    assert np.all(c.e[0] == 0) and np.all(c.s[0] == 0)
    tau = c.update(p, p)
    assert np.all(tau[0] == 0)


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="period_s"):
        PSMC(0.0, [1.0])
    with pytest.raises(ValueError, match="speed_limits"):
        PSMC(T, [-1.0])
    with pytest.raises(ValueError, match=r"PSMCGains\.kp"):
        PSMCGains(kp=-1.0)
    with pytest.raises(ValueError, match=r"desired must be a finite \(1, 2\)"):
        PSMC(T, [1.0]).update(np.zeros((2, 2)), np.zeros((1, 2)))
