"""Tests for envs.chains (CALVIN's long-horizon chains) and envs.symbolic (the transitions they follow)."""

import re
from collections import Counter

import numpy as np
import pytest

from envs import chains as ch
from envs.chains import TASK_CATEGORY, Chain, make_chains, symbolic_start_states
from envs.symbolic import CHAIN_TASK_NAMES, SYMBOLIC_KEYS, apply_task

COUNTS_1000 = [6] * 40 + [5] * 152


def state_key(state):
    return tuple(state[k] for k in SYMBOLIC_KEYS)


def replay(state, tasks):
    """Run tasks through apply_task; return the final state or None at the first failure."""
    for task in tasks:
        state = apply_task(state, task)
        if state is None:
            return None
    return state


def assert_valid_chain(chain):
    assert len(chain.tasks) == 5
    assert len(set(chain.tasks)) == 5
    assert len({TASK_CATEGORY[t] for t in chain.tasks}) == 5
    assert replay(chain.initial_state, chain.tasks) is not None, chain


def unshuffled_order(n_items, seed=0):
    """CALVIN's shuffle moves original item perm[k] to position k."""
    perm = list(range(n_items))
    np.random.RandomState(seed).shuffle(perm)
    return perm


@pytest.fixture(scope="module")
def eval_chains():
    return make_chains(1000)


@pytest.fixture(scope="module")
def eval_by_state(eval_chains):
    """Per start-state index, its evaluation task tuples in CALVIN's generation order."""
    index = {state_key(s): i for i, s in enumerate(symbolic_start_states())}
    original = [None] * 1000
    for k, orig in enumerate(unshuffled_order(1000)):
        original[orig] = eval_chains[k]
    per_state = [[] for _ in range(192)]
    for c in original:
        per_state[index[state_key(c.initial_state)]].append(c.tasks)
    return per_state


# ---------------------------------------------------------------- tables


def test_task_names_order_and_categories():
    assert len(CHAIN_TASK_NAMES) == 34 == len(set(CHAIN_TASK_NAMES))
    assert CHAIN_TASK_NAMES[:2] == ("rotate_red_block_right", "rotate_red_block_left")
    assert CHAIN_TASK_NAMES[6] == "push_red_block_right"
    assert CHAIN_TASK_NAMES[12:16] == ("move_slider_left", "move_slider_right", "open_drawer", "close_drawer")
    assert CHAIN_TASK_NAMES[16:19] == ("lift_red_block_table", "lift_red_block_slider", "lift_red_block_drawer")
    assert CHAIN_TASK_NAMES[25:29] == ("place_in_slider", "place_in_drawer", "stack_block", "unstack_block")
    assert CHAIN_TASK_NAMES[-1] == "push_into_drawer"
    assert set(TASK_CATEGORY) == set(CHAIN_TASK_NAMES)
    sizes = Counter(TASK_CATEGORY.values())
    assert sizes == {1: 12, 2: 2, 3: 2, 4: 3, 5: 3, 6: 3, 7: 2, 8: 4, 9: 1, 10: 1, 11: 1}
    assert TASK_CATEGORY["lift_blue_block_slider"] == 5 and TASK_CATEGORY["turn_off_led"] == 8
    assert SYMBOLIC_KEYS == ("led", "lightbulb", "slider", "drawer", "red_block", "blue_block", "pink_block", "grasped")


def test_symbolic_start_states():
    states = symbolic_start_states()
    assert len(states) == 192 == len({state_key(s) for s in states})
    assert states[0] == {
        "led": 0, "lightbulb": 0, "slider": "right", "drawer": "closed",
        "red_block": "table", "blue_block": "table", "pink_block": "slider_right", "grasped": 0,
    }  # fmt: skip
    assert state_key(states[-1])[:4] == (1, 1, "left", "open")
    for s in states:
        assert list(s) == list(SYMBOLIC_KEYS)
        blocks = [s["red_block"], s["blue_block"], s["pink_block"]]
        assert blocks.count("table") in (1, 2)
        assert blocks.count("slider_left") <= 1 and blocks.count("slider_right") <= 1
        assert s["grasped"] == 0
    # product order: the (led, lightbulb, slider, drawer) prefix changes every 12 states
    rank = {"right": 0, "left": 1, "closed": 0, "open": 1}
    prefixes = [(s["led"], s["lightbulb"], rank[s["slider"]], rank[s["drawer"]]) for s in states]
    assert prefixes == sorted(prefixes) and Counter(prefixes) == {p: 12 for p in set(prefixes)}
    states[0]["led"] = 1  # fresh dicts every call
    assert symbolic_start_states()[0]["led"] == 0


def test_apply_task_transitions():
    s0 = symbolic_start_states()[0]  # red, blue on table; pink in slider_right; slider right; drawer closed
    assert apply_task(s0, "rotate_red_block_left") == s0
    assert apply_task(s0, "rotate_pink_block_left") is None
    assert apply_task(s0, "move_slider_right") is None
    assert apply_task(s0, "move_slider_left")["slider"] == "left"
    # slider right covers the right compartment, so pink cannot be lifted until it moves
    assert apply_task(s0, "lift_pink_block_slider") is None
    lifted = apply_task(apply_task(s0, "move_slider_left"), "lift_pink_block_slider")
    assert lifted["pink_block"] == "grasped" and lifted["grasped"] == 1
    assert apply_task(lifted, "rotate_red_block_left") is None  # holding a block blocks everything else
    # two free blocks on the table: stack_block is ambiguous, so CALVIN rejects it
    assert apply_task(lifted, "stack_block") is None
    held = apply_task(s0, "lift_red_block_table")
    stacked = apply_task(held, "stack_block")
    assert (stacked["red_block"], stacked["blue_block"], stacked["grasped"]) == ("stacked_top", "stacked_bottom", 0)
    unstacked = apply_task(stacked, "unstack_block")
    assert (unstacked["red_block"], unstacked["blue_block"]) == ("table", "table")
    placed = apply_task(held, "place_in_slider")
    assert placed["red_block"] == "slider_right" and placed["grasped"] == 0
    assert apply_task(held, "place_in_drawer") is None
    drawer_open = apply_task(apply_task(s0, "open_drawer"), "lift_red_block_table")
    in_drawer = apply_task(drawer_open, "place_in_drawer")
    assert in_drawer["red_block"] == "drawer"
    assert apply_task(in_drawer, "lift_red_block_drawer")["red_block"] == "grasped"
    assert apply_task(apply_task(in_drawer, "close_drawer"), "lift_red_block_drawer") is None
    assert apply_task(s0, "turn_on_led")["led"] == 1 and apply_task(s0, "turn_off_led") is None
    assert apply_task(s0, "turn_on_lightbulb")["lightbulb"] == 1 and apply_task(s0, "turn_off_lightbulb") is None
    assert s0 == symbolic_start_states()[0]  # input not mutated


def test_push_into_drawer_needs_both_other_blocks_in_the_slider():
    state = dict(symbolic_start_states()[0], drawer="open")  # two blocks on the table
    assert apply_task(state, "push_into_drawer") is None
    one = dict(state, blue_block="slider_left")
    assert apply_task(one, "push_into_drawer") == dict(one, red_block="drawer")
    assert apply_task(dict(one, drawer="closed"), "push_into_drawer") is None


def test_apply_task_unknown_task():
    with pytest.raises(ValueError, match="fly"):
        apply_task(symbolic_start_states()[0], "fly")


# ---------------------------------------------------------------- evaluation chains


def test_eval_counts_per_state(eval_chains):
    assert len(eval_chains) == 1000
    index = {state_key(s): i for i, s in enumerate(symbolic_start_states())}
    per_state = Counter(index[state_key(c.initial_state)] for c in eval_chains)
    assert [per_state[i] for i in range(192)] == COUNTS_1000


def test_eval_order_is_one_seed0_shuffle_of_the_state_grouped_list(eval_chains):
    """Undoing RandomState(0).shuffle leaves the chains grouped by state in product order."""
    index = {state_key(s): i for i, s in enumerate(symbolic_start_states())}
    original = [None] * 1000
    for k, orig in enumerate(unshuffled_order(1000)):
        original[orig] = index[state_key(eval_chains[k].initial_state)]
    assert original == np.repeat(np.arange(192), COUNTS_1000).tolist()


def test_eval_chains_are_valid(eval_chains):
    assert [c.index for c in eval_chains] == list(range(1000))
    for c in eval_chains:
        assert isinstance(c, Chain)
        assert_valid_chain(c)
    assert {t for c in eval_chains for t in c.tasks} == set(CHAIN_TASK_NAMES)


def test_first_eval_chains(eval_chains):
    first = eval_chains[0]
    assert state_key(first.initial_state) == (1, 1, "left", "open", "slider_left", "table", "slider_right", 0)
    assert first.tasks == (
        "rotate_blue_block_right", "move_slider_right", "lift_red_block_slider", "place_in_slider",
        "turn_off_lightbulb",
    )  # fmt: skip
    assert eval_chains[1].tasks[:2] == ("turn_off_led", "push_into_drawer")
    assert eval_chains[2].tasks[:2] == ("lift_pink_block_slider", "place_in_slider")


def test_sampler_matches_legacy_choice():
    """Our batched shuffles draw exactly what np.random.choice(names, 5, replace=False) draws."""
    names = np.asarray(CHAIN_TASK_NAMES)
    for seed in (0, 7):
        rs = np.random.RandomState(seed)
        expected = [tuple(rs.choice(names, 5, replace=False).tolist()) for _ in range(1500)]
        rows = np.tile(np.arange(34), (1500, 1))
        rs = np.random.RandomState(seed)
        for row in rows:
            rs.shuffle(row)
        assert [tuple(names[r[:5]].tolist()) for r in rows] == expected


def test_batched_check_matches_apply_task(eval_chains):
    """The array lookup used for batches agrees with replaying apply_task, including on
    every one-task substitution of real chains (many valid until the last step)."""
    index = {state_key(s): i for i, s in enumerate(symbolic_start_states())}
    draws, starts = [], []
    for c in eval_chains[:60]:
        base = [CHAIN_TASK_NAMES.index(t) for t in c.tasks]
        for pos in range(5):
            for t in range(34):
                draws.append(base[:pos] + [t] + base[pos + 1 :])
                starts.append(index[state_key(c.initial_state)])
    draws = np.array(draws)
    states = symbolic_start_states()
    got = np.concatenate(
        [ch._valid_draws(ch._lookup().start_ids[i], draws[np.array(starts) == i]) for i in sorted(set(starts))]
    )
    order = np.argsort(starts, kind="stable")
    expected = []
    for k in order:
        tasks = [CHAIN_TASK_NAMES[t] for t in draws[k]]
        ok = len(set(tasks)) == 5 and len({TASK_CATEGORY[t] for t in tasks}) == 5
        expected.append(ok and replay(states[starts[k]], tasks) is not None)
    assert got.tolist() == expected
    assert 0 < sum(expected) < len(expected)


@pytest.mark.parametrize("state_index", [136, 184])
def test_sampler_matches_literal_calvin_loop(state_index):
    """Per state: RandomState(i); choice(names, 5, replace=False) until enough pass the rule."""
    state = symbolic_start_states()[state_index]
    rs = np.random.RandomState(state_index)
    names = np.asarray(CHAIN_TASK_NAMES)
    expected = []
    while len(expected) < 5:
        tasks = tuple(rs.choice(names, 5, replace=False).tolist())
        if len({TASK_CATEGORY[t] for t in tasks}) == 5 and replay(state, tasks) is not None:
            expected.append(tasks)
    got = ch._sample_for_state(np.random.RandomState(state_index), state_index, 5)
    assert [tuple(CHAIN_TASK_NAMES[t] for t in tk) for tk in got] == expected


@pytest.mark.parametrize("state_index", [16, 82, 90, 114, 139, 184])
def test_stored_eval_chains_regenerate(eval_by_state, state_index):
    """CALVIN's per-state loop (RandomState(i), draw until enough pass) reproduces the stored list."""
    count = COUNTS_1000[state_index]
    tasks = ch._sample_for_state(np.random.RandomState(state_index), state_index, count)
    assert [tuple(CHAIN_TASK_NAMES[t] for t in tk) for tk in tasks] == eval_by_state[state_index]


def test_stored_eval_chains_full_regeneration():
    """The stored table is exactly what the generator makes (~30 s: 7M legacy draws)."""
    assert ch._generate_eval_pairs(1000) == ch._eval_pairs(1000)


def test_make_chains_deterministic_and_leaves_global_rng(eval_chains):
    np.random.seed(123)
    before = np.random.get_state()
    ch._eval_pairs.cache_clear()
    again = make_chains(1000)
    small = make_chains(7)  # generated, not stored
    after = np.random.get_state()
    assert again == eval_chains
    assert small == make_chains(7)
    assert before[0] == after[0] and np.array_equal(before[1], after[1]) and before[2:] == after[2:]


def test_returned_chains_do_not_alias_the_cache():
    chains = make_chains(1000)
    chains[0].initial_state["led"] = 99
    assert make_chains(1000)[0].initial_state["led"] == 1
    with pytest.raises(AttributeError):
        chains[0].tasks = ()  # frozen


def test_small_n_follows_calvin_split(eval_by_state):
    """get_sequences(5): array_split gives states 0-4 one chain each, then the seed-0 shuffle."""
    small = make_chains(5)
    states = symbolic_start_states()
    original = [(states[i], eval_by_state[i][0]) for i in range(5)]
    expected = [original[k] for k in unshuffled_order(5)]
    assert [(c.initial_state, c.tasks) for c in small] == expected
    assert [c.index for c in small] == list(range(5))
    # So it is not the first 5 of the 1000, although every chain is one of them.
    assert small != make_chains(1000)[:5]


@pytest.mark.parametrize("n", [1, 5, 191, 192, 200, 1000, 2500])
def test_per_state_counts_are_array_split(n):
    assert ch._per_state_counts(n) == [len(part) for part in np.array_split(range(n), 192)]


# ---------------------------------------------------------------- training chains


N_TRAIN = 24  # one chain for each of states 0-23; each takes ~7000 draws


@pytest.fixture(scope="module")
def train_chains():
    return make_chains(N_TRAIN, seed=1)


def test_training_chains_valid_and_disjoint(train_chains, eval_chains, eval_by_state):
    assert len(train_chains) == N_TRAIN and [c.index for c in train_chains] == list(range(N_TRAIN))
    index = {state_key(s): i for i, s in enumerate(symbolic_start_states())}
    assert sorted(index[state_key(c.initial_state)] for c in train_chains) == list(range(N_TRAIN))
    for c in train_chains:
        assert_valid_chain(c)
    eval_pairs = {(state_key(c.initial_state), c.tasks) for c in eval_chains}
    train_pairs = [(state_key(c.initial_state), c.tasks) for c in train_chains]
    assert not eval_pairs.intersection(train_pairs)
    # make_chains(N_TRAIN) would hold the first eval chain of the same states
    first_eval = {(state_key(symbolic_start_states()[i]), eval_by_state[i][0]) for i in range(N_TRAIN)}
    assert not first_eval.intersection(train_pairs)


def test_training_chains_deterministic_per_seed(train_chains):
    ch._train_pairs.cache_clear()
    assert make_chains(N_TRAIN, seed=1) == train_chains
    other = make_chains(8, seed=2)
    assert [c.tasks for c in other] != [c.tasks for c in make_chains(8, seed=1)]


def test_training_sampler_skips_forbidden(eval_by_state):
    """With the eval RNG and the first eval chain forbidden, the sampler yields the second."""
    first, second = (tuple(CHAIN_TASK_NAMES.index(t) for t in tk) for tk in eval_by_state[0][:2])
    got = ch._sample_for_state(np.random.RandomState(0), 0, 1, frozenset({first}))
    assert got == [second]


@pytest.mark.parametrize("bad", [0, -3, "5", 2.0, True, None])
def test_make_chains_rejects_bad_n(bad):
    with pytest.raises(ValueError, match=re.escape(repr(bad))):
        make_chains(bad)


@pytest.mark.parametrize("bad", [-1, "1", 1.5, False])
def test_make_chains_rejects_bad_seed(bad):
    with pytest.raises(ValueError, match="seed"):
        make_chains(5, seed=bad)


def test_chains_reexports_the_split_modules():
    """envs.chains still offers what it held before envs.symbolic and envs.start_states were split off."""
    from envs import start_states, symbolic

    for name in ("CHAIN_TASK_NAMES", "SYMBOLIC_KEYS", "TRANSITIONS", "apply_task"):
        assert getattr(ch, name) is getattr(symbolic, name) and name in ch.__all__
    for name in ("EVAL_ROBOT_OBS", "fnv1_32", "initial_scene_obs"):
        assert getattr(ch, name) is getattr(start_states, name) and name in ch.__all__
