"""Expanding the inputs of a batch: globs with **, duplicates, the output, URLs."""

from __future__ import annotations

import os

import pytest

import magfit
from magfit.batch.inputs import check_patterns, expand, is_pattern


@pytest.fixture
def tree(tmp_path):
    for name in ("a/x.csv", "a/b/y.csv", "a/b/c/z.csv.gz", "a/b/skip.txt", "top.csv"):
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("t\n")
    bag = tmp_path / "a" / "bag2"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("x")
    return tmp_path


def test_double_star_spans_folders(tree):
    found = sorted(expand([str(tree / "**" / "*.csv*")]))
    names = [p.removeprefix(str(tree) + "/") for p in found]
    assert names == ["a/b/c/z.csv.gz", "a/b/y.csv", "a/x.csv", "top.csv"]


def test_a_bag_folder_is_an_input_and_other_folders_are_not(tree):
    found = [p.removeprefix(str(tree) + "/") for p in expand([str(tree / "a" / "*")])]
    assert sorted(found) == ["a/bag2", "a/x.csv"]


def test_each_file_once_and_literal_paths_as_given(tree):
    inputs = [str(tree / "top.csv"), str(tree / "*.csv"), str(tree / "missing.csv")]
    assert list(expand(inputs)) == [str(tree / "top.csv"), str(tree / "missing.csv")]


def test_files_inside_the_output_are_skipped(tree):
    out = tree / "fleet.csv"
    out.mkdir()
    (out / "part-00000.csv").write_text("path\n")
    found = list(expand([str(tree / "**" / "*.csv")], exclude=out))
    assert not [p for p in found if "fleet.csv" in p]
    assert len(found) == 3


def test_a_pattern_that_matches_nothing_is_a_usage_error(tree):
    check_patterns([str(tree / "**" / "*.csv")])
    with pytest.raises(magfit.InputError, match="no file matches"):
        check_patterns([str(tree / "**" / "*.ulg")])
    with pytest.raises(magfit.InputError, match="no input"):
        check_patterns([])
    assert is_pattern("a/**/b") and not is_pattern("a/b.csv")


def test_url_globs_through_fsspec():
    fsspec = pytest.importorskip("fsspec")
    for name in ("memory://fleetglob/u1/a.csv", "memory://fleetglob/u2/b.csv"):
        with fsspec.open(name, "wb") as handle:
            handle.write(b"t\n")
    found = list(expand(["memory://fleetglob/**/*.csv"]))
    assert [p.split("fleetglob/")[1] for p in found] == ["u1/a.csv", "u2/b.csv"]
    assert all(p.startswith("memory://") for p in found)
    for name in found:
        with fsspec.open(name, "rb") as handle:
            assert handle.read() == b"t\n"


@pytest.mark.parametrize(
    "pattern",
    ["**/*.csv*", "a/**/*.csv", "a/*/*.csv", "**/b/**/*", "*.csv", "a/b/[xy].csv", "a/**", "**"],
)
def test_the_lazy_walk_matches_glob(tree, pattern, monkeypatch):
    import glob

    (tree / ".hidden").mkdir()
    (tree / ".hidden" / "h.csv").write_text("t\n")
    (tree / "a" / ".dot.csv").write_text("t\n")
    monkeypatch.chdir(tree)
    from magfit.batch.inputs import _local_matches

    for root in ("", str(tree) + "/"):
        expected = sorted(glob.glob(root + pattern, recursive=True))
        found = sorted(_local_matches(root + pattern))
        # the files are the same (glob also lists the folder a trailing ** starts from)
        assert [p for p in expected if os.path.isfile(p)] == [
            p for p in found if os.path.isfile(p)
        ], (root, pattern)
        assert set(found) <= {p.rstrip("/") for p in expected}
