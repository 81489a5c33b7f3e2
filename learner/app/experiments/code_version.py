"""Which code an experiment's calls ran: the git commit of each, and an id of the files a run executes,
so that a grid trained over many commits can show whether its runs all ran one code version."""
from __future__ import annotations

import hashlib
import subprocess
from pathlib import Path
from typing import Any, Mapping

#: The files a run executes: the installed packages and their dependency pins.
RUN_CODE_PATHS = ("actors", "balancer", "learner", "motions", "nets", "protocol", "pyproject.toml",
                  "constraints.txt")
#: Modules that only write reports and projections from finished runs: they change nothing a run does.
REPORT_ONLY = tuple(f"learner/app/experiments/{name}.py"
                    for name in ("report", "figures", "frontier", "paper_claims", "projection", "code_version"))
_HERE = Path(__file__).resolve().parent


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=10,
                          check=True).stdout


def source_commit(out: Path, repo: Path = _HERE) -> dict[str, Any]:
    """The git commit of the code, whether tracked files outside ``out`` have uncommitted changes, and
    whether the run code itself has."""
    try:
        commit = _git(repo, "rev-parse", "HEAD").strip()
        dirty = _git(repo, "status", "--porcelain", "--untracked-files=no", "--", ":/",
                     f":(exclude){Path(out).resolve()}").strip()
        run_dirty = _git(repo, "status", "--porcelain", "--untracked-files=no", "--",
                         *(f":/{p}" for p in RUN_CODE_PATHS), *(f":(exclude,top){p}" for p in REPORT_ONLY)).strip()
        return {"commit": commit, "dirty": bool(dirty), "run_code_dirty": bool(run_dirty)}
    except (OSError, subprocess.SubprocessError):
        return {"commit": "unknown (not a git checkout)", "dirty": False}


def run_code_id(commit: str, repo: Path = _HERE) -> str | None:
    """12 hex digits naming the run code at ``commit`` (the blobs of RUN_CODE_PATHS but REPORT_ONLY);
    None where git does not know the commit."""
    try:
        listing = _git(repo, "ls-tree", "-r", "--full-tree", commit, "--", *RUN_CODE_PATHS)
    except (OSError, subprocess.SubprocessError):
        return None
    kept = [line for line in listing.splitlines() if line.split("\t", 1)[-1] not in REPORT_ONLY]
    return hashlib.sha1("\n".join(kept).encode()).hexdigest()[:12] if kept else None


def run_code_lines(meta: Mapping[str, Any], repo: Path = _HERE) -> list[str]:
    """results.md's line on whether every call that trained the grid ran the same run code."""
    sessions = meta.get("sessions") or []
    if not sessions:
        return []
    groups: dict[str, list[int]] = {}
    unknown = []
    for i, s in enumerate(sessions, 1):
        code = run_code_id(s.get("commit", ""), repo)
        if code is None or s.get("run_code_dirty", s.get("dirty")):
            unknown.append(i)
        else:
            groups.setdefault(code, []).append(i)
    what = ("the run code (every file a run executes: " + ", ".join(f"`{p}`" for p in RUN_CODE_PATHS)
            + ", report writers aside)")
    if len(groups) == 1 and not unknown:
        return [f"- {what}: `{next(iter(groups))}`, the same in all {len(sessions)} calls"]
    parts = [f"`{code}` (call{'s' if len(calls) > 1 else ''} {_calls(calls)})" for code, calls in groups.items()]
    if unknown:
        parts.append(f"not known exactly for call{'s' if len(unknown) > 1 else ''} {_calls(unknown)} "
                     f"(uncommitted changes, or a commit this checkout lacks)")
    return [f"- {what}: " + "; ".join(parts) + (" — not one version: `git diff` between the calls' commits "
                                                 "shows what changed" if len(groups) > 1 else "")]


def code_change_note(meta: Mapping[str, Any], repo: Path = _HERE) -> str | None:
    """A line for the start of a call whose run code differs from an earlier call's of the same grid
    (``meta["sessions"]``, this call last), or None where every call so far ran one version."""
    sessions = meta.get("sessions") or []
    if len(sessions) < 2:
        return None
    *earlier, this = sessions
    if this.get("run_code_dirty", this.get("dirty")):
        now = "this call's run code has uncommitted changes"
    else:
        code = run_code_id(this.get("commit", ""), repo)
        if code is None:
            return None  # not a git checkout: results.md says the version is not known
        before = {run_code_id(s.get("commit", ""), repo) for s in earlier if not s.get("run_code_dirty", s.get("dirty"))}
        if before <= {code}:
            return None
        now = f"this call's run code `{code}` differs from the grid's earlier calls'"
    return (f"note: {now}, so the grid's runs will not all have run one version (results.md lists each "
            f"call's); to train a grid on one version, run it from a checkout of one commit "
            f"(`git worktree add DIR COMMIT`) with its own venv")


def _calls(numbers: list[int]) -> str:
    return ", ".join(str(n) for n in numbers)
