"""csqp.replay: a recorded closed loop's MPC steps, each warm-started as the controller would."""

import numpy as np

from csqp.mpc import goal_index, shift
from csqp.ocp import OCP, OcpOptions
from csqp.replay import replay
from csqp.solver import Result, Status


def test_replay_warm_starts_from_the_last_new_plan(scenario, robot, tmp_path):
    ocp = OCP(scenario, robot, OcpOptions(K=1))
    sim = scenario.simulation
    stride = round(sim.mpc_period / sim.sim_dt)
    steps = 6
    t = np.arange(steps * stride) * sim.sim_dt + 3.97  # across the goal switch at 4 s
    rng = np.random.default_rng(3)
    q, v = rng.normal(size=(t.size, 7)), rng.normal(size=(t.size, 7))
    np.savez(tmp_path / "log.npz", t=t, q=q, v=v)
    plans = []

    def solve(step) -> Result:
        k = len(plans)
        xs, us = np.full((ocp.N + 1, ocp.nx), float(k)), np.full((ocp.N, ocp.nu), float(k))
        status = Status.TIME_BUDGET if k == 2 else Status.CONVERGED  # step 2: budget spent before any step
        plans.append((step, xs))
        return Result(xs=xs, us=us, status=status, iterations=0 if k == 2 else 1, qp_iterations=1, kkt=0.0,
                      cost=0.0, max_violation=0.0, duals=np.full(3, float(k)))

    seen = list(replay(tmp_path / "log.npz", scenario, ocp, solve))
    assert len(seen) == steps
    fraction = sim.mpc_period / ocp.dt
    for k, ((step, _), (recorded, _)) in enumerate(zip(seen, plans)):
        assert step is recorded
        assert np.array_equal(step.x0, np.concatenate([q[k * stride], v[k * stride]]))
        expected_goal = scenario.goals[goal_index(scenario, float(t[k * stride]))].name
        assert np.array_equal(step.params.matrix(ocp.layout, ocp.N), ocp.params(expected_goal).matrix(ocp.layout, ocp.N))
        if k == 0:
            assert step.warm_start is None
            continue
        source = k - 1 if k != 3 else 1  # the no-step result of step 2 is not a plan
        expected = shift(plans[source][1], fraction)
        expected[0] = seen[k - 1][0].x0 if k != 3 else seen[1][0].x0
        assert np.array_equal(step.warm_start.xs, expected)
        assert np.all(step.warm_start.duals == source)
