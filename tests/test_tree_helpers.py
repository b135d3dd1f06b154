"""The tree walks of posecli/kernels/kinematics.py (ancestors, depths, the ancestor matrix, the
deepest common ancestor) on a tree drawn by hand and against brute force on random trees whose
parents do not come before their children."""

from __future__ import annotations

import numpy as np
import pytest

from posecli.kernels.kinematics import (
    ancestor_matrix,
    ancestors,
    common_ancestor,
    is_below,
    tree_depths,
)

#            4
#        /   |   \
#       0    2    6
#       |        / \
#       1       3   5
#                   |
#                   7
PARENTS = np.array([4, 0, 4, 6, -1, 6, 4, 5])


def test_a_tree_by_hand():
    assert ancestors(PARENTS, 7) == [5, 6, 4]
    assert ancestors(PARENTS, 4) == []
    assert tree_depths(PARENTS).tolist() == [1, 2, 1, 2, 0, 2, 1, 3]
    assert is_below(PARENTS, 7, 6) and is_below(PARENTS, 7, 4)
    assert not is_below(PARENTS, 7, 7) and not is_below(PARENTS, 6, 7)
    assert not is_below(PARENTS, 1, 6)
    assert common_ancestor(PARENTS, [3, 7]) == 6
    assert common_ancestor(PARENTS, [5, 7]) == 5
    assert common_ancestor(PARENTS, [1, 7]) == 4
    assert common_ancestor(PARENTS, [7]) == 7
    assert common_ancestor(PARENTS, [3, 5, 7]) == 6
    anc = ancestor_matrix(PARENTS)
    assert np.flatnonzero(anc[7]).tolist() == [4, 5, 6, 7]
    assert np.flatnonzero(anc[:, 6]).tolist() == [3, 5, 6, 7]  # the subtree of 6


def random_tree(n, seed):
    """Joint k's parent is one of the joints before it, then the joints are renamed at random."""
    rng = np.random.default_rng(seed)
    first = np.array([-1] + [int(rng.integers(0, k)) for k in range(1, n)])
    perm = rng.permutation(n)  # new name of old joint k
    parents = np.full(n, -1)
    for k in range(1, n):
        parents[perm[k]] = perm[first[k]]
    return parents


@pytest.mark.parametrize("seed", range(5))
def test_against_brute_force(seed):
    n = 30
    parents = random_tree(n, seed)
    chains = []
    for j in range(n):  # the path to the root, walked here by hand
        path, k = [], parents[j]
        while k >= 0:
            path.append(int(k))
            k = parents[k]
        chains.append(path)
    assert [ancestors(parents, j) for j in range(n)] == chains
    assert tree_depths(parents).tolist() == [len(c) for c in chains]
    anc = ancestor_matrix(parents)
    for j in range(n):
        assert set(np.flatnonzero(anc[j])) == {j, *chains[j]}
    rng = np.random.default_rng(seed)
    for _ in range(20):
        picked = rng.choice(n, size=int(rng.integers(1, 4)), replace=False)
        common = set.intersection(*({int(j), *chains[j]} for j in picked))
        deepest = max(common, key=lambda a: len(chains[a]))
        assert common_ancestor(parents, picked) == deepest
