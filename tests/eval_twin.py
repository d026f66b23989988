"""A user's Follower that is `oracle` under another name, for the paired evaluation's tests
(tests/test_exp2_eval.py): built as an OracleFollower, it loads the state its Exp1 file holds,
which the test writes as the Exp2 oracle's own starting state."""

from ssrl.followers.modular import OracleFollower


def oracle_twin(goals, config, seed):
    return OracleFollower(goals, config, seed)
