"""scripts/setup.sh's set-up stamps, on a copy of the script with a stand-in venv (nothing installed, nothing fetched).

The stand-in ``.venv/bin/python`` logs what it is asked to run; ``ldconfig`` and ``chromium`` on PATH stand for the
system packages, so no apt-get runs either.
"""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
INSTALLING = "installing Python packages"

if shutil.which("bash") is None or shutil.which("sha256sum") is None:
    pytest.skip("scripts/setup.sh needs bash and sha256sum", allow_module_level=True)


def _executable(path: Path, text: str) -> None:
    path.write_text(text)
    path.chmod(path.stat().st_mode | stat.S_IXUSR)


@pytest.fixture
def checkout(tmp_path) -> Path:
    """A copy of the files setup.sh reads, a stand-in venv and stand-in system tools."""
    for name in ("scripts/setup.sh", "requirements.lock", "requirements-ray.lock", "pyproject.toml"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / name, tmp_path / name)
    (tmp_path / ".venv" / "bin").mkdir(parents=True)
    # Logs every call; fails a pip install of whatever lock file is named in fail_lock (the first line), if any.
    _executable(tmp_path / ".venv" / "bin" / "python", f"""#!/bin/sh
echo "$*" >> "{tmp_path}/python.log"
fail=$(cat "{tmp_path}/fail_lock" 2>/dev/null)
case "$*" in *"-r $fail"*) [ -n "$fail" ] && {{ echo "ERROR: no matching distribution" >&2; exit 1; }} ;; esac
exit 0
""")
    tools = tmp_path / "tools"
    tools.mkdir()
    _executable(tools / "ldconfig", "#!/bin/sh\necho 'libusb-1.0.so.0 (libc6,x86-64) => /lib/libusb-1.0.so.0'\n")
    _executable(tools / "chromium", "#!/bin/sh\nexit 0\n")
    return tmp_path


def _setup(checkout: Path, extras: str, succeeds: bool = True) -> tuple[str, list[str]]:
    """Runs the copy's setup.sh with ``RSLOS3D_EXTRAS=extras``: (its stdout, the pip runs it made)."""
    log = checkout / "python.log"
    log.unlink(missing_ok=True)
    env = {**os.environ, "RSLOS3D_EXTRAS": extras, "PYTHON": sys.executable,
           "PATH": f"{checkout / 'tools'}{os.pathsep}{os.environ['PATH']}"}
    result = subprocess.run(["bash", str(checkout / "scripts" / "setup.sh")], env=env, capture_output=True, text=True,
                            timeout=60)
    assert (result.returncode == 0) == succeeds, result.stderr
    runs = log.read_text().splitlines() if log.exists() else []
    return result.stdout, [run for run in runs if run.startswith("-m pip install")]


def _locks(pip_runs: list[str]) -> list[str]:
    return [run.split("-r ")[1].split()[0] for run in pip_runs if " -r " in run]


def test_a_venv_set_up_with_an_extra_is_up_to_date_for_a_run_without_it(checkout):
    out, pips = _setup(checkout, " ray")  # what scripts/test.sh asks for
    assert INSTALLING in out and _locks(pips) == ["requirements.lock", "requirements-ray.lock"]
    out, pips = _setup(checkout, "")  # then scripts/demo.sh: nothing to install
    assert INSTALLING not in out and pips == []
    out, pips = _setup(checkout, " ray")  # and the next test run neither
    assert INSTALLING not in out and pips == []


def test_only_the_parts_a_run_lacks_are_installed_and_a_changed_lock_reinstalls(checkout):
    out, pips = _setup(checkout, "")  # the demo first: the base only
    assert _locks(pips) == ["requirements.lock"] and any("-e ." in run for run in pips)
    out, pips = _setup(checkout, " ray")  # then the tests: the Ray extra only, on top
    assert _locks(pips) == ["requirements-ray.lock"] and not any("-e ." in run for run in pips)
    with open(checkout / "requirements.lock", "a") as lock:
        lock.write("# a new pin\n")
    out, pips = _setup(checkout, "")  # the base's lock changed: the base again
    assert _locks(pips) == ["requirements.lock"]
    out, pips = _setup(checkout, " ray")  # and the extra, installed on the new base
    assert _locks(pips) == ["requirements-ray.lock"]


def test_a_failed_install_writes_no_stamp_and_the_next_run_installs_again(checkout):
    (checkout / "fail_lock").write_text("requirements.lock")  # the registry out of reach, say
    _, pips = _setup(checkout, "", succeeds=False)
    assert _locks(pips) == ["requirements.lock"] and not (checkout / ".venv" / ".rslos3d-stamps" / "base").exists()
    (checkout / "fail_lock").unlink()
    out, pips = _setup(checkout, "")
    assert INSTALLING in out and _locks(pips) == ["requirements.lock"]
    out, pips = _setup(checkout, "")
    assert pips == []
