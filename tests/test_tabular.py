"""Finite-game theory: exact values, the robust Bellman operator, best responses, equilibrium checks."""

import numpy as np
import pytest

from sb3_rmarl.tabular import (
    StateAdversarialGame,
    adversarial_bellman_operator,
    adversary_best_response,
    agent_best_response,
    certify_no_equilibrium,
    cooperative_grid_game,
    deterministic_policy,
    evaluate,
    exploitability,
    guess_the_state_game,
    monte_carlo_values,
    random_admissible_adversaries,
    random_agent_policies,
    robust_agent_policy,
    robust_bellman_operator,
    robust_value_fixed_point,
    shapley_value_iteration,
    solve_matrix_game,
    solve_robust_equilibrium,
    truthful_adversaries,
    uniform_admissible_adversaries,
    uniform_agent_policies,
    worst_case_adversaries,
    zero_sum_game,
)
from sb3_rmarl.tabular.search import all_deterministic_policies


def random_game(rng, num_states=4, action_counts=(2, 3), radius=1.0, gamma=0.9, zero_sum=False):
    shape = (num_states, *action_counts)
    transitions = rng.dirichlet(np.ones(num_states), size=shape)
    rewards = rng.normal(size=(len(action_counts), *shape))
    if zero_sum:
        rewards[1] = -rewards[0]
    coordinates = np.arange(num_states, dtype=float)
    return StateAdversarialGame.from_radius(transitions, rewards, gamma, radius, state_coordinates=coordinates)


def value_iteration(rewards, transitions, gamma, tolerance=1e-12):
    """Textbook value iteration (independent of the library's policy iteration)."""
    values = np.zeros(rewards.shape[0])
    while True:
        new = (rewards + gamma * transitions @ values).max(axis=1)
        if np.abs(new - values).max() < tolerance:
            return new
        values = new


def value_2x2(payoff):
    """Closed-form value of a 2x2 zero-sum matrix game (row player maximises)."""
    maximin, minimax = payoff.min(axis=1).max(), payoff.max(axis=0).min()
    if np.isclose(maximin, minimax):
        return maximin
    (a, b), (c, d) = payoff
    return (a * d - b * c) / (a + d - b - c)


# ---------------------------------------------------------------- validation


def _base():
    transitions = np.full((2, 2, 2), 0.5)
    rewards = np.zeros((1, 2, 2))
    return transitions, rewards, np.ones((1, 2, 2), dtype=bool)


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda t, r, a: (t, r[0], a, 0.9), "rewards must have shape"),
        (lambda t, r, a: (t[:, :1], r, a, 0.9), "transitions must have shape"),
        (lambda t, r, a: (t * 2, r, a, 0.9), r"transitions\[\(0, 0\)\] sums to 2"),
        (lambda t, r, a: (t - np.array([0.6, -0.6]) * [[1], [1]], r, a, 0.9), "negative probability"),
        (lambda t, r, a: (t, r * np.nan, a, 0.9), "rewards contains non-finite"),
        (lambda t, r, a: (t, r, a, 1.0), r"gamma must be a number in \[0, 1\), got 1.0"),
        (lambda t, r, a: (t, r, a, "0.9"), "gamma must be a number"),
        (lambda t, r, a: (t, r, a, np.ones((5, 5))), r"gamma must be a number in \[0, 1\), got <ndarray of shape"),
        (lambda t, r, a: (t, r, a[:, :1], 0.9), "admissible must have shape"),
        (lambda t, r, a: (t, r, a & ~np.eye(2, dtype=bool), 0.9), r"admissible\[0, 0, 0\] is False"),
    ],
)
def test_bad_games_raise_one_line_value_errors(change, match):
    with pytest.raises(ValueError, match=match) as error:
        transitions, rewards, admissible, gamma = change(*_base())
        StateAdversarialGame(transitions, rewards, gamma, admissible)
    assert "\n" not in str(error.value)


def test_bad_policies_and_arguments_raise_one_line_value_errors():
    game = guess_the_state_game()
    pi, chi = uniform_agent_policies(game), truthful_adversaries(game)
    cases = [
        (lambda: evaluate(game, pi * 2, chi), "pi has 2 policies for 1 agents"),
        (lambda: evaluate(game, [np.ones((2, 3)) / 3], chi), r"pi\[0\] must have shape \(2, 2\)"),
        (lambda: evaluate(game, [np.array([[0.5, 0.6], [0.5, 0.5]])], chi), r"pi\[0\] row 0 sums to 1.1"),
        (lambda: evaluate(game, pi, [np.array([[1.0, 0.0], [1.5, -0.5]])]), r"chi\[0\] has a negative"),
        (lambda: adversary_best_response(game, pi, chi, 1), "agent must be an index"),
        (lambda: robust_agent_policy(game, np.array([0.5, 0.6])), "initial_distribution must be a probability"),
        (lambda: solve_robust_equilibrium(game, method="gda"), "method must be"),
        (lambda: solve_robust_equilibrium(game, iterations=0), "iterations must be an integer"),
        (lambda: certify_no_equilibrium(cooperative_grid_game()), "needs a one-agent game"),
        (lambda: StateAdversarialGame.from_radius(*_base()[:2], 0.9, -1.0, distances=np.zeros((2, 2))), "radius"),
        (
            lambda: StateAdversarialGame.from_radius(*_base()[:2], 0.9, 1.0),
            "exactly one of distances or state_coordinates",
        ),
    ]
    for call, match in cases:
        with pytest.raises(ValueError, match=match) as error:
            call()
        assert "\n" not in str(error.value)
    # an adversary may only show admissible states
    corridor = cooperative_grid_game(radius=1.0)
    far = np.eye(corridor.num_states)[[8] * corridor.num_states]  # always shows (2,2)
    with pytest.raises(ValueError, match=r"chi\[0\] shows state 8 in true state 0, which is not admissible"):
        evaluate(corridor, uniform_agent_policies(corridor), [far, far])


def test_admissible_sets_follow_definition_1():
    game = cooperative_grid_game(radius=1.0)
    # l1 radius 1 on (x1, x2): the state itself and the states one coordinate step away
    assert game.admissible[0, 4].sum() == 5 and game.admissible[0, 0].sum() == 3
    assert cooperative_grid_game(radius=0.0).admissible[0].sum() == 9
    assert np.array_equal(game.admissible[0], game.admissible[0].T)


# ---------------------------------------------------------------- evaluation and the Bellman operators


def test_evaluate_agrees_with_monte_carlo_rollouts():
    rng = np.random.default_rng(0)
    game = cooperative_grid_game(radius=1.0)
    pi, chi = random_agent_policies(game, rng), random_admissible_adversaries(game, rng)
    exact = evaluate(game, pi, chi)
    for state in (0, 4):
        mean, error = monte_carlo_values(game, pi, chi, state, num_episodes=4000, horizon=120, seed=state)
        assert np.all(np.abs(mean - exact[:, state]) < 4 * error + 1e-3), (mean, exact[:, state], error)


def test_robust_bellman_operators_are_gamma_contractions():
    rng = np.random.default_rng(1)
    for _ in range(5):
        game = random_game(rng, gamma=rng.uniform(0.5, 0.95))
        pi, chi = random_agent_policies(game, rng), random_admissible_adversaries(game, rng)
        for agent in range(game.num_agents):
            for _ in range(5):
                v, z = rng.normal(scale=5, size=(2, game.num_states))
                distance = np.abs(v - z).max()
                robust = robust_bellman_operator(game, pi, chi, agent, v).values
                robust_z = robust_bellman_operator(game, pi, chi, agent, z).values
                assert np.abs(robust - robust_z).max() <= game.gamma * distance + 1e-12
                fixed = adversarial_bellman_operator(game, pi, chi, agent, v)
                fixed_z = adversarial_bellman_operator(game, pi, chi, agent, z)
                assert np.abs(fixed - fixed_z).max() <= game.gamma * distance + 1e-12


def test_robust_bellman_operator_is_the_literal_max_min_and_its_fixed_point_is_theorem_2s():
    rng = np.random.default_rng(2)
    game = random_game(rng, num_states=3, action_counts=(2, 2))
    pi, chi = random_agent_policies(game, rng), random_admissible_adversaries(game, rng)
    agent, v = 1, rng.normal(size=game.num_states)
    step = robust_bellman_operator(game, pi, chi, agent, v)
    # brute force eq. (15): max over deterministic pi^i (enough: f_s is linear in every row), min over h
    brute = np.full(game.num_states, -np.inf)
    for actions in all_deterministic_policies(game.num_states, 2):
        trial = [p for p in pi]
        trial[agent] = deterministic_policy(actions, 2)
        worst = adversarial_bellman_operator(game, trial, chi, agent, v)
        brute = np.maximum(brute, worst)
    np.testing.assert_allclose(step.values, brute, atol=1e-12)
    # iterating Psi converges to the unique fixed point of eq. (13) (Banach, Theorem 2)
    values = np.zeros(game.num_states)
    for _ in range(400):
        values = robust_bellman_operator(game, pi, chi, agent, values).values
    fixed_point, _ = robust_value_fixed_point(game, pi, chi, agent)
    np.testing.assert_allclose(values, fixed_point, atol=1e-10)
    # the fixed-policy operator's fixed point is the value against the best-responding adversary
    values = np.zeros(game.num_states)
    for _ in range(400):
        values = adversarial_bellman_operator(game, pi, chi, agent, values)
    np.testing.assert_allclose(values, adversary_best_response(game, pi, chi, agent).values, atol=1e-10)


# ---------------------------------------------------------------- radius 0: the classical special cases


def test_radius_zero_mdp_matches_value_iteration():
    rng = np.random.default_rng(3)
    transitions = rng.dirichlet(np.ones(5), size=(5, 3))
    rewards = rng.normal(size=(1, 5, 3))
    game = StateAdversarialGame.from_radius(transitions, rewards, 0.9, 0.0, state_coordinates=np.arange(5.0))
    optimal = value_iteration(rewards[0], transitions, 0.9)
    search = solve_robust_equilibrium(game, iterations=50, stage_iterations=10)
    assert search.found and search.exploitability.value <= 1e-9
    np.testing.assert_allclose(search.values[0], optimal, atol=1e-9)
    robust = robust_agent_policy(game)
    assert robust.objective == pytest.approx(optimal.mean(), abs=1e-9)
    response = agent_best_response(game, uniform_agent_policies(game), truthful_adversaries(game), 0)
    assert response.certified_optimal and response.uniformly_best
    np.testing.assert_allclose(response.values, optimal, atol=1e-9)


def test_radius_zero_zero_sum_matches_shapley_value_iteration():
    rng = np.random.default_rng(4)
    for game in (zero_sum_game(radius=0.0), random_game(rng, 3, (2, 2), radius=0.0, zero_sum=True)):
        shapley = shapley_value_iteration(game)
        # the reference Shapley iteration below uses the closed-form 2x2 value, not the library's LP
        values = np.zeros(game.num_states)
        for _ in range(500):
            q = game.rewards[0] + game.gamma * game.transitions @ values
            values = np.array([value_2x2(q[s]) for s in range(game.num_states)])
        np.testing.assert_allclose(shapley.values, values, atol=1e-8)
        search = solve_robust_equilibrium(game, iterations=200, stage_iterations=50)
        assert search.found, str(search)
        np.testing.assert_allclose(search.values[0], shapley.values, atol=1e-3)
        np.testing.assert_allclose(search.values[1], -shapley.values, atol=1e-3)
        # Shapley's stationary strategies form a robust perfect Nash equilibrium at radius 0
        score = exploitability(game, list(shapley.strategies), truthful_adversaries(game))
        assert score.value <= 1e-7


def test_matrix_game_solver_is_optimal():
    rng = np.random.default_rng(5)
    assert solve_matrix_game(np.array([[0, -1, 1], [1, 0, -1], [-1, 1, 0.0]])).value == pytest.approx(0, abs=1e-12)
    for _ in range(100):
        payoff = rng.normal(size=rng.integers(1, 6, size=2))
        solution = solve_matrix_game(payoff)
        assert (solution.row_strategy @ payoff).min() >= solution.value - 1e-9
        assert (payoff @ solution.column_strategy).max() <= solution.value + 1e-9
        if payoff.shape == (2, 2):
            assert solution.value == pytest.approx(value_2x2(payoff), abs=1e-9)


# ---------------------------------------------------------------- best responses and exploitability


def test_adversary_best_response_never_worse_than_random_perturbations():
    rng = np.random.default_rng(6)
    for _ in range(4):
        game = random_game(rng, num_states=5, radius=2.0)
        pi, chi = random_agent_policies(game, rng), random_admissible_adversaries(game, rng)
        for agent in range(game.num_agents):
            best = adversary_best_response(game, pi, chi, agent)
            assert np.all(best.gain >= -1e-10)
            for _ in range(20):
                random_chi = [c for c in chi]
                random_chi[agent] = random_admissible_adversaries(game, rng)[agent]
                assert np.all(best.values <= evaluate(game, pi, random_chi)[agent] + 1e-10)


def test_exploitability_is_nonnegative_and_zero_at_known_equilibria():
    rng = np.random.default_rng(7)
    for _ in range(5):
        game = random_game(rng)
        score = exploitability(game, random_agent_policies(game, rng), random_admissible_adversaries(game, rng))
        for gains in (
            score.agent_gain,
            score.adversary_gain,
            score.adversary_policy_gain,
            score.agent_policy_gain_bound,
        ):
            assert np.all(gains >= 0)
        assert score.value > 0
    # a corridor where "right" is optimal everywhere: adversaries are powerless, whatever they show
    transitions = np.zeros((4, 2, 4))
    for s in range(4):
        transitions[s, 0, max(s - 1, 0)] = transitions[s, 1, min(s + 1, 3)] = 1
    rewards = np.zeros((1, 4, 2))
    rewards[0, 3] = 1.0
    game = StateAdversarialGame.from_radius(transitions, rewards, 0.9, 1.0, state_coordinates=np.arange(4.0))
    always_right = [deterministic_policy([1] * 4, 2)]
    for chi in (random_admissible_adversaries(game, rng), uniform_admissible_adversaries(game)):
        score = exploitability(game, always_right, chi)
        assert score.value <= 1e-12 and score.is_equilibrium() and not score.conflicts


def test_agent_best_response_needs_randomisation_on_perceived_states():
    # states A, B, G: the adversary shows A in B; "left" in A stays, "right" goes to B, "left" in B
    # pays 1 and ends in G, "right" in B goes back to A. Deterministic rows at A earn nothing.
    transitions, rewards = np.zeros((3, 2, 3)), np.zeros((1, 3, 2))
    transitions[0, 0, 0] = transitions[0, 1, 1] = transitions[1, 0, 2] = transitions[1, 1, 0] = 1
    transitions[2, :, 2] = 1
    rewards[0, 1, 0] = 1
    admissible = np.eye(3, dtype=bool)[None].copy()
    admissible[0, 1, 0] = True
    game = StateAdversarialGame(transitions, rewards, 0.9, admissible, state_names=("A", "B", "G"))
    chi = [np.eye(3)[[0, 0, 2]]]
    response = agent_best_response(game, uniform_agent_policies(game), chi, 0, np.array([1.0, 0, 0]))
    assert response.deterministic_search_exact and response.best_deterministic_objective == pytest.approx(0)
    # reference optimum over a fine grid of P(right | perceived A)
    grid = [
        np.linalg.solve(np.array([[1 - 0.9 * (1 - p), -0.9 * p], [-0.9 * p, 1]]), np.array([0, 1 - p]))[0]
        for p in np.linspace(0, 1, 2001)
    ]
    assert response.objective == pytest.approx(max(grid), abs=1e-5) and response.randomisation_gain > 0.6
    assert np.all(response.values <= response.upper_bound_values + 1e-12) and not response.certified_optimal
    # from B alone the best policy is "always left" (value 1), which earns 0 from A: no uniform best
    assert response.state_wise_best_values[1] == pytest.approx(1.0) and not response.uniformly_best


# ---------------------------------------------------------------- no equilibrium, and the robust agent policy


def test_no_equilibrium_example_is_proven_by_exhaustive_grid_search():
    game = guess_the_state_game()
    certificate = certify_no_equilibrium(game, resolution=100)
    assert certificate.proven and certificate.grid_points == 101**2
    assert certificate.certified_gap == pytest.approx(0.49)
    # independent check over a joint grid of agent AND adversary policies: with Q*(left) = (10, 9),
    # Q*(right) = (9, 10), V* = 10, exploitability = max over states of max(agent gain, adversary gain)
    p = np.linspace(0, 1, 51)  # P(say_left | perceived left / right)
    c = np.linspace(0, 1, 11)  # P(show left | true left / right)
    p_left, p_right, c_left, c_right = np.meshgrid(p, p, c, c, indexing="ij", sparse=True)
    gaps = []
    for c_true, correct in ((c_left, (p_left, p_right)), (c_right, (1 - p_left, 1 - p_right))):
        payoff = 9 + c_true * correct[0] + (1 - c_true) * correct[1]  # eq. (11) at this true state
        gaps.append(np.maximum(10 - payoff, payoff - (9 + np.minimum(*correct))))
    total = np.maximum(*gaps)
    assert total.min() > 0.3  # exploitability >= 1/3 on every grid point: never an equilibrium
    rng = np.random.default_rng(8)
    for _ in range(5):
        i, j, k, m = rng.integers(0, 51), rng.integers(0, 51), rng.integers(0, 11), rng.integers(0, 11)
        pi = [np.array([[p[i], 1 - p[i]], [p[j], 1 - p[j]]])]
        chi = [np.array([[c[k], 1 - c[k]], [c[m], 1 - c[m]]])]
        assert exploitability(game, pi, chi).value == pytest.approx(total[i, j, k, m], abs=1e-9)
    search = solve_robust_equilibrium(game, iterations=30, stage_iterations=10)
    assert not search.found and search.exploitability.value > 0.3 and "NO candidate" in str(search)
    assert {conflict.perceived_state for conflict in search.exploitability.conflicts} == {0, 1}


def test_robust_agent_policy_on_the_no_equilibrium_example():
    game = guess_the_state_game()
    from_left = robust_agent_policy(game, np.array([1.0, 0.0]))
    from_right = robust_agent_policy(game, np.array([0.0, 1.0]))
    assert from_left.deterministic_search_exact
    assert from_left.objective == pytest.approx(5.5) and from_right.objective == pytest.approx(5.5)
    np.testing.assert_allclose(from_left.pi[0][:, 0], 1.0)  # always say_left
    # the policy best from left is worse from right: no policy is optimal in every state
    assert from_left.worst_case.values[0, 1] < from_right.objective - 0.9
    assert robust_agent_policy(game).objective == pytest.approx(5.0)
    assert from_left.objective <= from_left.clean_optimum


def test_worst_case_adversaries_match_individual_best_responses_for_one_agent():
    rng = np.random.default_rng(9)
    transitions = rng.dirichlet(np.ones(4), size=(4, 3))
    game = StateAdversarialGame.from_radius(
        transitions, rng.normal(size=(1, 4, 3)), 0.8, 1.0, state_coordinates=np.arange(4.0)
    )
    pi = random_agent_policies(game, rng)
    team = worst_case_adversaries(game, pi, np.ones(1))
    single = adversary_best_response(game, pi, truthful_adversaries(game), 0)
    np.testing.assert_allclose(team.weighted_values, single.values, atol=1e-10)


def test_examples_module_prints_every_example(capsys):
    from sb3_rmarl.tabular.examples import run_guess_the_state, run_zero_sum

    run_guess_the_state()
    run_zero_sum()
    out = capsys.readouterr().out
    assert "no robust perfect Nash equilibrium exists" in out and "true left needs {say_left}" in out
    assert "Shapley value iteration" in out and "NO candidate" in out
