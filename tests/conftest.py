"""Shared test set-up: Rerun analytics off, headless matplotlib, the ``slow`` marker, vcan lock.

The suite runs serially or under pytest-xdist (``-n auto``); ``-m "not slow"`` is the
quick run, the full command runs everything.
"""

import fcntl
import os
import shutil
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

#: whole modules that are slow: the curriculum trainer, the hardware-in-the-loop runs and the
#: wheel built and installed outside the checkout
SLOW_MODULES = {
    "tests/test_learning.py",
    "tests/test_hil.py",
    "tests/test_hil_telemetry.py",
    "tests/test_hil_vcan.py",
    "tests/test_wheel.py",
}

#: single tests (every parametrisation) that take more than about 5 s
SLOW_TESTS = {
    "tests/drivers/test_drivers_codec.py::test_fuzz_decoders_then_good_frame_still_decodes",
    "tests/drivers/test_drivers_codec.py::test_receiver_accepts_what_the_codec_encodes",
    "tests/drivers/test_drivers_e2e.py::test_fuzz_checker_never_raises",
    "tests/drivers/test_drivers_framing.py::test_fuzz_stream_garbage_and_truncation_then_good_frame",
    "tests/test_compiled_world.py::test_curriculum_with_validations_equal",
    "tests/test_compiled_world.py::test_training_runs_equal",
    "tests/test_fuzz_inputs.py::test_robot_configs_campaign",
    "tests/test_fuzz_inputs.py::test_scenario_files_campaign",
    "tests/test_fuzz_inputs.py::test_table_files_campaign",
    "tests/test_ranging.py::test_both_paths_agree_with_other_body_orientations_where_the_sidestep_acts",
    "tests/test_ranging.py::test_the_batched_rollout_and_the_runtime_agree_with_and_without_ranging",
    "tests/test_ranging.py::test_the_ranging_update_put_off_until_the_command_is_out_changes_no_decision",
    "tests/test_ranging.py::test_with_ir_loss_both_paths_hold_vanished_robots_alike",
    "tests/test_sensing.py::test_reflection_distances_are_exact_against_sampling",
    "tests/test_sim_cli.py::test_wall_following_is_switched_on_both_runners",
    "tests/test_unstick.py::test_batched_evaluation_agrees_with_the_runtime_path",
    "tests/test_unstick.py::test_both_code_paths_run_a_jam_alike_when_the_draws_are_deterministic",
    "tests/test_unstick.py::test_greedy_stops_until_stalled_then_draws_among_the_best_moves",
    "tests/test_wall_follow.py::test_a_robot_goes_round_a_long_wall_across_its_path_on_both_code_paths",
    "tests/test_wall_follow.py::test_the_runtime_parked_robots_are_the_vectorised_ones",
}


def pytest_sessionstart(session):
    if hasattr(session.config, "workerinput"):
        return  # an xdist worker: the controlling process has done it before starting workers
    # rerun-sdk 0.41 reads no environment switch for this; its own CLI writes the opt-out
    rerun = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    if Path(rerun).exists():
        subprocess.run([rerun, "analytics", "disable"], capture_output=True, timeout=60)


def pytest_collection_modifyitems(config, items):
    """Mark SLOW_MODULES and SLOW_TESTS ``slow``; warn about a listed test that is gone."""
    root = Path(config.rootpath)
    modules = {}
    for item in items:
        module = Path(item.path).relative_to(root).as_posix()
        test = f"{module}::{item.nodeid.split('::', 1)[-1].split('[', 1)[0]}"
        modules.setdefault(module, getattr(item, "module", None))
        if module in SLOW_MODULES or test in SLOW_TESTS:
            item.add_marker(pytest.mark.slow)
    stale = sorted(
        t
        for t in SLOW_TESTS
        if (m := t.split("::", 1))[0] in modules and modules[m[0]] is not None and not hasattr(modules[m[0]], m[1])
    )
    if stale:
        warnings.warn(pytest.PytestWarning(f"tests/conftest.py SLOW_TESTS names no such test: {stale}"), stacklevel=1)


@pytest.fixture(autouse=True)
def _one_vcan_user_at_a_time(request):
    """SocketCAN vcan interfaces are the machine's, not a process's: vcan tests take turns
    (across xdist workers and concurrent runs)."""
    if request.node.get_closest_marker("vcan") is None:
        yield
        return
    path = Path(tempfile.gettempdir()) / f"locirl-hw-vcan-{os.getuid()}.lock"
    with open(path, "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


@pytest.fixture
def rigs():
    """Lock-step daemon rigs (``daemon_fakes.Rig``) made by name, closed after the test."""
    from daemon_fakes import Rig, closing_rigs

    yield from closing_rigs(Rig)
