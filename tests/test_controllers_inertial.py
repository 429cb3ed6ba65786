"""Full inertial adaptation (issue 12, item 6): `estimate="inertial"` of AdaptiveCTC and
SlotineLi, ten parameters per link, physically consistent at every step.

Oracles: the pseudo-inertia algebra against its definition (tr(G J(d)) = g . d) and the
single-link `pseudo_inertia` written separately; the torque of an estimate against
Pinocchio's RNEA on a model carrying that estimate; each law's Lyapunov derivative from
central differences of V (Bregman divergence of log det, Lee, Kwon & Park 2018) and of
M(q), which must equal -s^T K_D s (Slotine-Li) or -psi^T Q psi (ACTC) exactly in continuous
time; consistency checked after every update by `consistency_problem`, which tests J > 0
and, independently, mass > 0 and the inertia about the CoM (plant/inertia.py). The
thesis cases run through the real FMU and master.
"""

from __future__ import annotations

import warnings

import numpy as np
import pinocchio as pin
import pytest
from rk4 import rk4_step

from controllers import AdaptiveCTC, JointSines, SlotineLi, lyapunov_P, pseudo_inertia
from controllers.inertial import (
    NP,
    InertialEstimate,
    consistency_problem,
    gradient_matrices,
    parameters_of,
    pseudo_inertias,
)
from cosim.runner import run_scenario
from cosim.scenario import ScenarioError, check, load
from plant.robot import Robot

DT = 1e-3
# Pinocchio's dynamic parameters per body: m, mc, Ixx, Ixy, Iyy, Ixz, Iyz, Izz; ours put
# Ixz before Iyy (tests/test_plant_pinocchio.py).
PIN_ORDER = [0, 1, 2, 3, 4, 5, 7, 6, 8, 9]


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot.irb6620()


@pytest.fixture(scope="module")
def traj() -> JointSines:
    return JointSines.irb6620_default()


def _closed_loop(plant, traj, ctrl, T, after_update=None):
    """1 kHz controller, torque held over the step, plant by RK4 on the SOA forward
    dynamics, started on the trajectory; the block gets the acceleration of the torque it
    just applied. `after_update(k)` runs after every update. Returns the joint errors."""
    n = plant.dof
    steps = int(round(T / DT))
    q, qd, _ = traj.evaluate(0.0)
    x = {k: np.zeros(n) for k in ("q_d", "qd_d", "qdd_d", "q", "qd", "qdd")}
    err = np.empty((steps, n))
    for k in range(steps):
        t = k * DT
        d = traj.outputs(t, {})
        for key in ("q_d", "qd_d", "qdd_d"):
            x[key][:] = d[key]
        x["q"][:], x["qd"][:] = q, qd
        err[k] = d["q_d"] - q
        tau = ctrl.outputs(t, x)["tau"].copy()
        a1 = plant.forward_dynamics(q, qd, tau)
        x["qdd"][:] = a1
        ctrl.update(t, x)
        if after_update is not None:
            after_update(k)
        q, qd = rk4_step(plant, q, qd, tau, DT, a1)
    return err


def test_pseudo_inertia_algebra(robot):
    rng = np.random.default_rng(3)
    pi = robot.inertial_parameters
    J = pseudo_inertias(pi)
    for i in range(robot.dof):  # the single-link helper of PayloadAdaptiveCTC
        np.testing.assert_allclose(J[i], pseudo_inertia(pi[NP * i:NP * (i + 1)]), rtol=0,
                                   atol=1e-13)
    back = parameters_of(J, np.empty_like(pi))
    np.testing.assert_allclose(back, pi, rtol=0, atol=1e-12)
    for _ in range(5):  # G is the gradient seen against pseudo-inertias
        g, d = rng.normal(size=pi.size), rng.normal(size=pi.size)
        G = gradient_matrices(g)
        assert np.allclose(G, np.swapaxes(G, 1, 2))
        assert np.einsum("nij,nji->", G, pseudo_inertias(d)) == pytest.approx(g @ d, rel=1e-12)
    assert consistency_problem(pi) is None
    # a violated triangle inequality (Izz > Ixx + Iyy about the CoM) is named, by link
    bad = pi.copy()
    bad[NP * 3 + 9] += 10.0 * (bad[NP * 3 + 4] + bad[NP * 3 + 7])
    assert "link 3" in consistency_problem(bad)


def test_geodesic_step_stays_consistent_where_euler_does_not(robot, monkeypatch):
    """The natural law's sampled step J+ = L expm(c L^T G L) L^T against the Euler step
    J + c J G J of the same law: equal to first order, but for a long step only the
    geodesic one is positive definite; with the trust region (STEP_LIMIT) a run of large
    random gradients stays consistent."""
    import controllers.inertial as inertial

    est = InertialEstimate(robot.inertial_parameters, "test")
    J0 = pseudo_inertias(est.pi)
    L = np.linalg.cholesky(J0)
    rng = np.random.default_rng(5)
    g = rng.normal(size=est.pi.size)
    G = gradient_matrices(g)
    lam = np.linalg.eigvalsh(np.swapaxes(L, 1, 2) @ G @ L)      # per link
    for c_rel, agree in ((1e-6, True), (3.0, False)):
        c = c_rel / np.abs(lam).max(axis=1)                      # per-link step length
        monkeypatch.setattr(inertial, "STEP_LIMIT", 10.0)        # no trust region here
        est.reset()
        est.configure_natural(c, 1.0)
        est.natural_step(g)
        geo = pseudo_inertias(est.pi)
        euler = J0 + c[:, None, None] * (J0 @ G @ J0)
        assert np.linalg.eigvalsh(geo)[:, 0].min() > 0.0
        if agree:
            np.testing.assert_allclose(geo, euler, rtol=0, atol=1e-9 * np.abs(J0).max())
        else:
            assert np.linalg.eigvalsh(euler)[:, 0].min() < 0.0
    monkeypatch.undo()
    est.reset()
    est.configure_natural(np.full(robot.dof, 1e6), 1.0)
    stuck = rng.normal(size=est.pi.size)  # the same gradient every step: a stuck robot
    for _ in range(200):
        est.natural_step(stuck)
        assert consistency_problem(est.pi) is None
    assert est.limited_steps == 200 and est.min_eigenvalue > 0.0
    # 200 steps of 5 % in one direction run past the guard (1e-3 J_0 <= J <= 1e3 J_0),
    # which holds J there
    assert est.guarded_steps > 0
    L0inv = np.linalg.inv(np.linalg.cholesky(J0))
    ratios = np.linalg.eigvalsh(L0inv @ pseudo_inertias(est.pi) @ np.swapaxes(L0inv, 1, 2))
    assert ratios.min() >= 1e-3 * (1 - 1e-6) and ratios.max() <= 1e3 * (1 + 1e-6)


def test_estimate_torque_matches_pinocchio(robot, traj, tmp_path):
    """tau = Y(q, qd, qdd) pi_hat for an estimate after adaptation equals Pinocchio's RNEA
    on the robot's URDF with every body's inertia replaced by that estimate."""
    model = robot.scaled(1.5)
    actc = AdaptiveCTC(model, 100.0, 20.0, 0.0, None, None, adaptation="composite",
                       estimate="inertial")
    _closed_loop(robot, traj, actc, 0.3)
    pi_hat = actc.inertial_estimates
    assert not np.allclose(pi_hat, model.inertial_parameters)  # it has moved
    assert not np.any(robot.armature) and not np.any(robot.friction[0])
    pm = pin.buildModelFromUrdf(str(robot.to_urdf(tmp_path / "irb.urdf")))
    pm.gravity = pin.Motion(np.asarray(robot.gravity, float), np.zeros(3))
    for i in range(robot.dof):
        p = pi_hat[NP * i:NP * (i + 1)]
        dyn = np.empty(NP)
        dyn[PIN_ORDER] = p
        pm.inertias[i + 1] = pin.Inertia.FromDynamicParameters(dyn)
    pd = pm.createData()
    rng = np.random.default_rng(7)
    for _ in range(20):
        q, qd, qdd = (rng.uniform(-1.5, 1.5, 6) for _ in range(3))
        ref = pin.rnea(pm, pd, q, qd, qdd)
        ours = robot.regressor(q, qd, qdd) @ pi_hat
        assert np.max(np.abs(ours - ref)) <= 1e-9 * np.max(np.abs(ref))
        # and the block's mass matrix of the estimate is Pinocchio's CRBA
        M = pin.crba(pm, pd, q)
        M = np.triu(M) + np.triu(M, 1).T
        np.testing.assert_allclose(actc._mass_matrix_hat(q), M, rtol=0,
                                   atol=1e-9 * np.abs(M).max())


def _bregman(pi_true, pi_hat, gains):
    """sum_i d_F(pi_i || pi_hat_i) / gamma_i, F = -log det J (log-det divergence)."""
    J, Jh = pseudo_inertias(pi_true), pseudo_inertias(pi_hat)
    out = 0.0
    for i in range(J.shape[0]):
        X = np.linalg.solve(Jh[i], J[i])
        out += (np.trace(X) - np.linalg.slogdet(X)[1] - 4.0) / gains[i]
    return out


def _rate(law_pi_hat, g, gains):
    """The continuous-time natural law pi_hat_dot from J_dot = gamma J G J."""
    J = pseudo_inertias(law_pi_hat)
    Jd = gains[:, None, None] * (J @ gradient_matrices(g) @ J)
    return parameters_of(Jd, np.empty_like(law_pi_hat))


def _mdot(robot, q, qd, h=1e-6):
    return (robot.mass_matrix(q + h * qd) - robot.mass_matrix(q - h * qd)) / (2 * h)


def test_lyapunov_derivative_of_the_natural_laws(robot):
    """Continuous time, one state, a wrong consistent estimate: dV/dt computed from V's own
    definition (central differences along the law's pi_hat_dot and the plant's motion)
    equals the laws' claim -s^T K_D s (Slotine-Li) and -psi^T Q psi (ACTC)."""
    rng = np.random.default_rng(11)
    model = robot.scaled(1.7)
    pi = robot.inertial_parameters
    n, h = robot.dof, 1e-6
    q, qd, q_d, qd_d, qdd_d = (rng.uniform(-1, 1, n) for _ in range(5))
    x = {"q_d": q_d, "qd_d": qd_d, "qdd_d": qdd_d, "q": q, "qd": qd}
    # Slotine-Li: V = 1/2 s^T M s + sum_i d_F / gamma_i
    kd = np.full(n, 50.0)
    sl = SlotineLi(model, 10.0, kd, 0.3, None, None, estimate="inertial")
    gains = sl._gnat
    tau = sl.outputs(0.0, x)["tau"].copy()
    s = sl.s.copy()
    g = -sl._W.T @ s                          # the law's gradient, -Y^T s
    pid = _rate(sl.inertial_estimates, g, gains)
    qdd = robot.forward_dynamics(q, qd, tau)
    M = robot.mass_matrix(q)
    sdot = qdd - (qdd_d - 10.0 * (qd - qd_d))  # s = qd - qd_r, qd_r' = qdd_d - Lambda q~'
    dV_s = s @ M @ sdot + 0.5 * s @ _mdot(robot, q, qd) @ s
    ph = sl.inertial_estimates
    dV_p = (_bregman(pi, ph + h * pid, gains) - _bregman(pi, ph - h * pid, gains)) / (2 * h)
    claim = -s @ (kd * s)
    assert dV_s + dV_p == pytest.approx(claim, rel=1e-5)
    # without the parameter term the identity fails far outside that tolerance
    assert abs(dV_s - claim) > 1e-2 * abs(claim)
    # ACTC: V = psi^T P psi + 2 sum_i d_F / gamma_i (psi = [e; e'], e = q_d - q)
    actc = AdaptiveCTC(model, 100.0, 20.0, 0.3, None, None, estimate="inertial")
    gains = actc._gnat
    xa = {**x, "qdd": np.zeros(n)}             # tau does not read qdd; update does
    tau = actc.outputs(0.0, xa)["tau"].copy()
    qdd = robot.forward_dynamics(q, qd, tau)
    xa["qdd"][:] = qdd
    P = lyapunov_P(100.0, 20.0, dof=n)
    psi = np.r_[q_d - q, qd_d - qd]
    psid = np.r_[qd_d - qd, qdd_d - qdd]
    Mh = actc._mass_matrix_hat(q)
    W = robot.regressor(q, qd, qdd)
    g = W.T @ np.linalg.solve(Mh, P[n:, :] @ psi)
    pid = _rate(actc.inertial_estimates, g, gains)
    ph = actc.inertial_estimates
    dV = 2 * psi @ P @ psid + 2 * (
        _bregman(pi, ph + h * pid, gains) - _bregman(pi, ph - h * pid, gains)) / (2 * h)
    Q = np.diag(np.r_[np.full(n, 50.0), np.full(n, 19.5)])
    assert dV == pytest.approx(-psi @ Q @ psi, rel=1e-5)
    # the block's own update steps along that rate (the same g, gamma dt): to first order
    # where the step is short (links 1-4), in the same direction where it is long (the
    # light wrist links: the geodesic step curves, the trust region shortens it)
    actc.update(0.0, xa)
    step = (actc.inertial_estimates - ph).reshape(-1, NP)
    want = (DT * pid).reshape(-1, NP)
    np.testing.assert_allclose(step[:4], want[:4], rtol=0, atol=1e-4 * np.abs(want[:4]).max())
    cos = np.sum(step * want, 1) / np.linalg.norm(step, axis=1) / np.linalg.norm(want, axis=1)
    assert np.all(cos > 0.99), cos


@pytest.mark.parametrize("kind, factor", [("composite", 1.5), ("natural", 2.0),
                                          ("slotine", 1.5)])
def test_consistent_after_every_update(robot, traj, kind, factor):
    """Every link's ten parameters physically consistent after every update of a 1.5 s
    run, the estimate moving toward the plant's parameters (the truth is the model / f)."""
    model = robot.scaled(factor)
    if kind == "composite":
        ctrl = AdaptiveCTC(model, 100.0, 20.0, 0.0, None, None, adaptation="composite",
                           estimate="inertial")
    elif kind == "natural":  # gradient law, the masses law's Gamma_i = 5 m_i^2
        ctrl = AdaptiveCTC(model, 100.0, 20.0, AdaptiveCTC.gamma_scaled(model.masses, 5.0),
                           None, None, estimate="inertial")
    else:
        kd = 20.0 * np.diag(model.mass_matrix(traj.evaluate(0.0)[0]))
        ctrl = SlotineLi(model, 10.0, kd, AdaptiveCTC.gamma_scaled(model.masses, 1.0),
                         None, None, estimate="inertial")
    problems = []

    def check_step(k):
        p = consistency_problem(ctrl.inertial_estimates)
        if p is not None:
            problems.append((k, p))

    _closed_loop(robot, traj, ctrl, 1.5, check_step)
    assert not problems, problems[:3]
    assert ctrl.min_pseudo_inertia_eigenvalue > 0.0
    assert ctrl._inertial.updates == 1500
    pi, pi0, est = (robot.inertial_parameters, model.inertial_parameters,
                    ctrl.inertial_estimates)
    # where excited: the torque the estimate predicts along the path so far, against
    # the plant's (the model's own error is (f - 1) times the torque)
    states = zip(*traj.sample(np.linspace(0.0, 1.5, 31)), strict=True)
    Ys = [robot.regressor(q, qd, qdd) for q, qd, qdd in states]
    e0 = np.mean([np.linalg.norm(Y @ (pi0 - pi)) for Y in Ys])
    e1 = np.mean([np.linalg.norm(Y @ (est - pi)) for Y in Ys])
    assert e1 < (1e-3 if kind == "composite" else 0.5) * e0, (e0, e1)
    if kind == "composite":  # least squares: every link mass at the truth within 1.5 s
        np.testing.assert_allclose(est[::NP] / pi[::NP], 1.0, atol=1e-2)


def test_known_friction_and_armature_stay_out_of_the_estimate(robot, traj):
    """The model's armature and friction are known terms (as in the masses law): with
    them in plant and model, the least-squares estimate still lands on the true masses."""
    plant = robot._replace(viscous=np.full(6, 30.0), coulomb=np.full(6, 5.0),
                           armature=np.full(6, 2.0))
    actc = AdaptiveCTC(plant.scaled(1.5), 100.0, 20.0, 0.0, None, None,
                       adaptation="composite", estimate="inertial")
    _closed_loop(plant, traj, actc, 1.0)
    np.testing.assert_allclose(actc.estimates / plant.masses, 1.0, atol=2e-3)


CASES = [(study, f) for study in ("joint", "ellipse") for f in (0.5, 1.5, 2.0)]
# Shortened from the thesis's 20 s to 4 s (settled window 2-4 s): both laws identify
# every link within the first second (README), so the comparison is the same one; the
# 20 s figures are the README's (`soacosim sweep inertial`).
SECONDS = 4.0
# "No worse": both sit at the exact-model floor (CTC with the true model), where changes
# of the estimate by 1e-4 move the RMS by a few per mille; 1 % above masses-only counts
# as no worse, anything measurably worse fails.
NO_WORSE = 1.01


def _run(name, **controller):
    sc = load(name).with_changes(controller=controller, master={"duration": SECONDS})
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no guard warning, nothing else either
        return run_scenario(sc, None, progress=False)


@pytest.mark.parametrize("study, factor", CASES)
def test_thesis_cases_no_worse_than_masses(study, factor):
    """The default adaptive setting (composite least squares) with estimate = "inertial"
    against masses-only, same gains, through the FMU: whole and settled RMS no worse,
    every logged estimate consistent, links converged toward the truth."""
    res_i, inertial = _run(f"{study}_actc-inertial_x1.5", mass_factor=factor)
    _, masses = _run(f"{study}_actc-recommended_x1.5", mass_factor=factor)
    assert inertial["controller"] == "actc-inertial"
    assert masses["controller"] == "actc-recommended"
    for key in ("rms_error_rad", "rms_error_settled_rad"):
        assert inertial[key] <= NO_WORSE * masses[key], (key, inertial[key], masses[key])
    assert inertial["inertial_consistent"] and inertial["inertial_min_eigenvalue"] > 0
    assert not inertial["diverged"] and inertial["saturation_ratio"] == 0.0
    np.testing.assert_allclose(inertial["estimate_ratio"], 1.0, atol=5e-3)
    # all ten parameters of every link: from the model's (x f) to near the plant's
    truth = Robot.irb6620().inertial_parameters
    final = res_i["actc.inertial_hat"][-1]
    assert np.linalg.norm(final - truth) < 0.05 * abs(factor - 1) * np.linalg.norm(truth)
    assert np.min([np.linalg.eigvalsh(pseudo_inertias(p))[:, 0].min()
                   for p in res_i["actc.inertial_hat"]]) > 0.0


def test_refused_combinations(robot):
    model = robot.scaled(1.5)
    m0 = model.masses
    with pytest.raises(ValueError, match="composite' needs gamma = 0"):
        AdaptiveCTC(model, 100.0, 20.0, 5.0, None, None, adaptation="composite",
                    estimate="inertial")
    with pytest.raises(ValueError, match="m_min / m_max are not used"):
        AdaptiveCTC(model, 100.0, 20.0, 5.0, 0.1 * m0, 10 * m0, estimate="inertial")
    with pytest.raises(ValueError, match="sigma-modification is not supported"):
        SlotineLi(model, 10.0, 100.0, 1.0, None, None, sigma=0.1, estimate="inertial")
    with pytest.raises(ValueError, match="adapt_payload is not used"):
        AdaptiveCTC(model.with_payload(10.0), 100.0, 20.0, 5.0, None, None,
                    adapt_payload=True, estimate="inertial")
    with pytest.raises(ValueError, match="not a matrix"):
        AdaptiveCTC(model, 100.0, 20.0, np.eye(6), None, None, estimate="inertial")
    with pytest.raises(ValueError, match="estimate = 'full'; allowed: masses, inertial"):
        SlotineLi(model, 10.0, 100.0, 1.0, None, None, estimate="full")
    with pytest.raises(ValueError, match="adaptation='composite' needs estimate='inertial'"):
        SlotineLi(model, 10.0, 100.0, 0.0, 0.1 * m0, 10 * m0, adaptation="composite")
    with pytest.raises(ValueError, match="composite' needs gamma = 0"):
        SlotineLi(model, 10.0, 100.0, 1.0, None, None, adaptation="composite",
                  estimate="inertial")
    with pytest.raises(ValueError, match="adaptation = 'hybrid'; allowed"):
        SlotineLi(model, 10.0, 100.0, 1.0, None, None, adaptation="hybrid")
    # masses stays the default, compiled, with the same ports
    a = AdaptiveCTC(model, 100.0, 20.0, 0.0, 0.1 * m0, 10 * m0, adaptation="composite")
    assert a.parameters["native"] in (True, False) and a.inertial_estimates is None
    assert [p.name for p in a.output_ports] == ["tau", "m_hat"]
    b = AdaptiveCTC(model, 100.0, 20.0, 0.0, None, None, adaptation="composite",
                    estimate="inertial")
    assert [p.name for p in b.output_ports] == ["tau", "m_hat", "inertial_hat"]
    assert b.parameters["native"] is False


def test_scenario_field(tmp_path):
    base = {"controller": {"type": "actc", "estimate": "inertial", "adaptation": "composite",
                           "gamma": 0.0}}
    assert check(base)["controller"]["estimate"] == "inertial"
    sl = {"controller": {"type": "slotine", "estimate": "inertial"}}
    assert check(sl)["controller"]["estimate"] == "inertial"
    with pytest.raises(ScenarioError, match=r"\[controller\].estimate is not used by "
                                            r"controller type 'ctc'"):
        check({"controller": {"type": "ctc", "estimate": "inertial"}})
    with pytest.raises(ScenarioError, match=r"\[controller\].m_min_factor is not used: "
                                            r"\[controller\].estimate is 'inertial'"):
        check({"controller": {**base["controller"], "m_min_factor": 0.1}})
    with pytest.raises(ScenarioError, match="needs gamma = 0"):
        check({"controller": {**base["controller"], "gamma": 5.0}})
    sl_ls = {"controller": {"type": "slotine", "estimate": "inertial",
                            "adaptation": "composite", "gamma": 0.0}}
    assert check(sl_ls)["controller"]["adaptation"] == "composite"
    with pytest.raises(ScenarioError, match=r"adaptation = 'composite' with type = "
                                            r"'slotine' needs estimate = 'inertial'"):
        check({"controller": {"type": "slotine", "adaptation": "composite", "gamma": 0.0}})
    with pytest.raises(ScenarioError, match="needs gamma = 0"):
        check({"controller": {**sl_ls["controller"], "gamma": 1.0}})
    with pytest.raises(ScenarioError, match="estimate = 'payload' needs type = 'actc'"):
        check({"controller": {"type": "slotine", "estimate": "payload"}})
    with pytest.raises(ScenarioError, match="allowed|one of|must be"):
        check({"controller": {"type": "actc", "estimate": "full"}})


def test_interval_prediction_error_is_second_order(robot, traj):
    """Slotine-Li's composite law needs no measured acceleration: a torque held over one
    sample equals Y(q_mid, qd_mid, (qd+ - qd) / dt) pi + known to O(dt^2). Oracle: the
    plant integrated over the sample by fine RK4; the residual falls 4x per halved dt
    and, at the 1 ms sample, is below 1e-6 of the torque (measured 1.4e-7), the relative
    accuracy it leaves the least-squares estimate."""
    pi = robot.inertial_parameters
    q, qd, qdd = traj.evaluate(0.37)
    tau = robot.inverse_dynamics(q, qd, qdd) + 50.0  # any held torque

    def residual(dt):
        x, v, h = q.copy(), qd.copy(), dt / 20
        for _ in range(20):  # classical RK4 on (q, qd), as _closed_loop
            x, v = rk4_step(robot, x, v, tau, h)
        Y = robot.regressor((q + x) / 2, (qd + v) / 2, (v - qd) / dt)
        return np.linalg.norm(tau - Y @ pi)

    r1, r2 = residual(1e-3), residual(5e-4)
    assert 3.0 < r1 / r2 < 5.0, (r1, r2)
    assert r1 < 1e-6 * np.linalg.norm(tau), (r1, np.linalg.norm(tau))


# Slotine-Li inertial (composite, the scenarios' setting) against masses-only Slotine-Li
# (gradient, Gamma_i = (f m_i)^2, its scenarios' setting) in the same case through the FMU.
# 2 s keeps the test quick (settled window 1-2 s): the least-squares estimate is at the
# truth within ~0.1 s, the masses-only law is still adapting, so the 20 s comparison
# (README, 10-40x in favour of inertial) is the same one. Margin: none; inertial must not
# be worse at all (measured 2 s ratios: docs/references.md §3).
SL_SECONDS = 2.0
SL_NO_WORSE = 1.0


@pytest.mark.parametrize("factor", [0.5, 1.5, 2.0])
def test_slotine_li_inertial_no_worse_than_masses(factor):
    def run(name):
        sc = load(name).with_changes(controller={"mass_factor": factor},
                                     master={"duration": SL_SECONDS})
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            return run_scenario(sc, None, progress=False)

    res_i, inertial = run("joint_slotine-li-inertial_x1.5")
    _, masses = run("joint_slotine-li_x1.5")
    assert inertial["controller"] == "slotine-li-inertial"
    assert masses["controller"] == "slotine-li"
    for key in ("rms_error_rad", "rms_error_settled_rad"):
        assert inertial[key] <= SL_NO_WORSE * masses[key], (key, inertial[key], masses[key])
    assert not inertial["diverged"] and inertial["saturation_ratio"] == 0.0
    # every logged estimate (one a step) physically consistent, by two checkers
    pis = res_i["slotine.inertial_hat"]
    assert len(pis) == int(round(SL_SECONDS / DT)) + 1
    assert inertial["inertial_consistent"] and inertial["inertial_min_eigenvalue"] > 0
    assert all(consistency_problem(p) is None for p in pis[::50])
    np.testing.assert_allclose(inertial["estimate_ratio"], 1.0, atol=2e-3)


def test_study_checks_inertial_against_masses_only():
    """cosim.thesis.acceptance: an inertial row present beside its masses-only peer is
    checked no worse on both RMS, consistent and unsaturated; every case name exists."""
    from cosim.thesis import INERTIAL_CASES, acceptance

    for name in INERTIAL_CASES:
        load(name)

    def rec(ctrl, whole, settled, **kw):
        return {"study": "joint", "mass_factor": 1.5, "controller": ctrl,
                "rms_error_rad": whole, "rms_error_settled_rad": settled,
                "saturation_ratio": 0.0, "diverged": False, "estimate_ratio": [1.0] * 6} | kw

    recs = [rec("ctc", 1.3e-2, 1.3e-2), rec("slotine-li", 7.6e-4, 2.7e-4),
            rec("slotine-li-inertial", 3.8e-5, 3.4e-5, inertial_consistent=True)]
    checks = acceptance(recs)
    names = [f"joint x1.5: slotine-li-inertial no worse than slotine-li ({w} RMS)"
             for w in ("whole", "settled")]
    assert all(checks[n] for n in names)
    assert checks["joint x1.5: slotine-li-inertial physically consistent at every logged step"]
    assert checks["joint x1.5: slotine-li-inertial did not diverge"]
    # the natural law's measured x1.5 row (docs/references.md §3): worse settled, fails
    recs[2].update(rms_error_rad=5.6e-4, rms_error_settled_rad=6.0e-4, diverged=True,
                   inertial_consistent=False)
    checks = acceptance(recs)
    assert checks[names[0]] and not checks[names[1]]
    assert not checks["joint x1.5: slotine-li-inertial physically consistent at every "
                      "logged step"]
    assert not checks["joint x1.5: slotine-li-inertial did not diverge"]
