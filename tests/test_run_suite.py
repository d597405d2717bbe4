"""tests/run_suite.py's split of the test files into parallel processes."""

from pathlib import Path

from tests import run_suite

FILES = sorted((Path(__file__).parent).glob("test_*.py"))


def test_every_file_in_exactly_one_shard():
    for n in (1, 2, 3):
        groups = run_suite.shards(FILES, n)
        flat = [f for g in groups for f in g]
        assert sorted(flat) == FILES and len(flat) == len(set(flat))
        assert len(groups) == min(n, len(FILES))


def test_shards_are_balanced():
    """Greedy longest-first: shards differ by at most the heaviest unit's weight."""
    loads = [sum(map(run_suite.weight_s, g)) for g in run_suite.shards(FILES, 2)]
    units = run_suite._units(FILES)
    assert max(loads) - min(loads) <= max(sum(map(run_suite.weight_s, u)) for u in units)


def test_files_sharing_a_fixture_stay_together():
    for n in (2, 3):
        for group in run_suite.TOGETHER:
            homes = {i for i, g in enumerate(run_suite.shards(FILES, n)) for f in g
                     if f.name in group}
            assert len(homes) == 1, group


def test_weights_name_existing_files():
    """A weight for a file that no longer exists is a stale table."""
    names = {f.name for f in FILES}
    assert set(run_suite.WEIGHT_S) <= names, set(run_suite.WEIGHT_S) - names
