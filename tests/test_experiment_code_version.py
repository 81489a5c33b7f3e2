"""results.md's run-code line (an id of the files a run executes at each call's commit: the same when only
docs, tests or report writers changed, different when run code did, unknown for uncommitted changes), and
the note a call gets when its run code differs from the grid's earlier calls."""
import subprocess

from learner.app.experiments.code_version import code_change_note, run_code_id, run_code_lines, source_commit


def _git(repo, *args):
    return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, check=True).stdout.strip()


def _commit(repo, files, message):
    for name, text in files.items():
        path = repo / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    _git(repo, "add", "-A")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", message)
    return _git(repo, "rev-parse", "HEAD")


def _new_repo(tmp_path):
    """A git repository holding run code, a report writer and docs, at its first commit."""
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    first = _commit(repo, {"actors/env.py": "a = 1\n", "learner/app/experiments/report.py": "r = 1\n",
                           "docs/x.md": "x\n"}, "first")
    return repo, first


def test_the_run_code_id_follows_the_files_a_run_executes(tmp_path):
    repo, first = _new_repo(tmp_path)
    docs = _commit(repo, {"docs/x.md": "y\n", "learner/app/experiments/report.py": "r = 2\n",
                          "tests/test_x.py": "t = 1\n"}, "docs, a report writer and a test")
    code = _commit(repo, {"actors/env.py": "a = 2\n"}, "run code")
    assert run_code_id(first, repo) == run_code_id(docs, repo) != run_code_id(code, repo)
    assert run_code_id("0" * 40, repo) is None

    sessions = [{"commit": first, "dirty": False}, {"commit": docs, "dirty": False}]
    (line,) = run_code_lines({"sessions": sessions}, repo)
    assert f"`{run_code_id(first, repo)}`, the same in all 2 calls" in line
    (line,) = run_code_lines({"sessions": sessions + [{"commit": code, "dirty": False}]}, repo)
    assert f"`{run_code_id(first, repo)}` (calls 1, 2); `{run_code_id(code, repo)}` (call 3)" in line
    assert "not one version" in line
    # uncommitted changes to run code make a call's code unknown; elsewhere (run_code_dirty false) they do not
    dirty = [{"commit": code, "dirty": True}, {"commit": code, "dirty": True, "run_code_dirty": False}]
    (line,) = run_code_lines({"sessions": dirty}, repo)
    assert f"`{run_code_id(code, repo)}` (call 2); not known exactly for call 1" in line


def test_source_commit_tells_run_code_changes_from_other_changes(tmp_path):
    repo, head = _new_repo(tmp_path)
    out = repo / "results"
    assert source_commit(out, repo) == {"commit": head, "dirty": False, "run_code_dirty": False}
    (repo / "docs" / "x.md").write_text("changed\n")
    (repo / "learner/app/experiments/report.py").write_text("r = 2\n")
    assert source_commit(out, repo) == {"commit": head, "dirty": True, "run_code_dirty": False}
    (repo / "actors" / "env.py").write_text("a = 2\n")
    assert source_commit(out, repo)["run_code_dirty"] is True


def test_a_call_is_told_when_its_run_code_differs_from_the_grids_earlier_calls(tmp_path):
    repo, first = _new_repo(tmp_path)
    docs = _commit(repo, {"docs/x.md": "y\n"}, "docs")
    code = _commit(repo, {"actors/env.py": "a = 2\n"}, "run code")

    def note(*sessions):
        return code_change_note({"sessions": list(sessions)}, repo)

    assert note({"commit": first, "dirty": False}) is None  # the first call
    assert note({"commit": first, "dirty": False}, {"commit": docs, "dirty": False}) is None  # same run code
    changed = note({"commit": first, "dirty": False}, {"commit": docs, "dirty": False}, {"commit": code, "dirty": False})
    assert changed.startswith(f"note: this call's run code `{run_code_id(code, repo)}` differs from the grid's "
                              f"earlier calls'") and "git worktree add" in changed
    uncommitted = note({"commit": first, "dirty": False}, {"commit": first, "dirty": True, "run_code_dirty": True})
    assert "this call's run code has uncommitted changes" in uncommitted
    assert note({"commit": first, "dirty": False}, {"commit": first, "dirty": True, "run_code_dirty": False}) is None
