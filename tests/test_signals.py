"""A stage stopped by SIGTERM (kill, CI time-outs, DVC cancellation) or SIGINT leaves no
partial file, and its worker processes end with it."""
import os
import signal
import subprocess
import sys
import time

import psutil
import pytest
import yaml

from lfo.world.demonstrations import simulate

from .conftest import ROOT


@pytest.fixture(scope="module")
def missions(tiny_cfg, tmp_path_factory):
    root = tmp_path_factory.mktemp("signals")
    params = root / "params.yaml"
    params.write_text(yaml.safe_dump(tiny_cfg.to_dict()))
    simulate(tiny_cfg, root / "episodes", workers=1)
    return root, params


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=lambda s: signal.Signals(s).name)
def test_a_stopped_stage_leaves_no_partial_file(missions, tmp_path, signum):
    root, params = missions
    out = tmp_path / "obs"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "LFO_TRACKING": "0"}
    proc = subprocess.Popen([sys.executable, str(ROOT / "stages" / "extract.py"), "--params", str(params),
                             "--episodes", str(root / "episodes"), "--out", str(out),
                             "--metrics", str(tmp_path / "metrics.json"), "--workers", "2"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        stage, deadline = psutil.Process(proc.pid), time.monotonic() + 60
        # stop it mid-work: its temp tables open and its pool's workers decoding missions
        while not (list(out.glob(".*.lfo-tmp.*")) and stage.children()) and proc.poll() is None \
                and time.monotonic() < deadline:
            time.sleep(0.002)
        assert proc.poll() is None, "the stage ended before it could be stopped: the test proves nothing"
        assert list(out.glob(".*.lfo-tmp.*")), "no temp file appeared"
        workers = stage.children(recursive=True)
        proc.send_signal(signum)  # to the stage process alone, as kill and DVC do
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signum, err
    assert "Traceback" not in err, err
    assert sorted(p.name for p in out.iterdir()) == [], "partial or temp files left behind"
    gone, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive, f"worker processes outlived the stage: {alive}"


def _lose_a_stop(signum):
    """Handle ``signum`` inside a ``__del__``, a callback whose exceptions Python only
    prints (in the stage it was logging's at-fork hook during a worker's fork): the
    object is collected at once, and the stop its handler raises there is lost."""
    from lfo.io import atomic

    class Finalised:
        def __del__(self):
            atomic.on_signal(signum, None)  # what the kernel's signal runs here

    Finalised()


def test_a_stop_lost_in_a_callback_still_stops_the_stage(tmp_path, capfd):
    """A signal handled inside a callback whose exceptions Python only prints (here a
    __del__; in the stage it was logging's at-fork hook during a worker's fork) must not
    let the stage finish: the next commit raises the stop again, writes nothing, and
    prints no traceback.  After the stoppable block, outputs are written again."""
    import gc

    from lfo.io import atomic

    target = tmp_path / "out.json"
    with pytest.raises(atomic.Stopped) as stop:
        with atomic.stoppable():
            _lose_a_stop(signal.SIGTERM)
            gc.collect()
            atomic.write_text(target, "{}")
    assert stop.value.signum == signal.SIGTERM and stop.value.code == 128 + signal.SIGTERM
    assert list(tmp_path.iterdir()) == [], "an output appeared after a stop"
    assert "Traceback" not in capfd.readouterr().err
    atomic.write_text(target, "{}")  # the stop state ends with the block
    assert target.read_text() == "{}"


def test_a_lost_stop_ends_the_parallel_map_between_tasks():
    from lfo.io import atomic
    from lfo.parallel import imap_ordered

    done = []

    def task(i):
        if i == 1:
            _lose_a_stop(signal.SIGINT)
        done.append(i)
        return i

    with pytest.raises(KeyboardInterrupt):
        with atomic.stoppable():
            list(imap_ordered(task, range(5), workers=1))
    assert done == [0, 1], "the map went on after the stop"


def test_after_a_lost_stop_a_further_signal_stops_at_once():
    """The lost stop must not leave the stage deaf: the next signal raises where it lands
    (a training run has no checkpoint for minutes)."""
    from lfo.io import atomic

    with pytest.raises(KeyboardInterrupt):
        with atomic.stoppable():
            _lose_a_stop(signal.SIGTERM)
            atomic.on_signal(signal.SIGINT, None)  # a further signal, before any checkpoint
            pytest.fail("the further signal was ignored")


def test_a_lost_stop_ends_the_process_pool_map_and_its_workers():
    """The pool path: a stop lost in the stage process while workers compute ends the map
    at its next wait, and no worker process outlives it."""
    from lfo.io import atomic
    from lfo.parallel import imap_ordered

    here = psutil.Process()
    before = {p.pid for p in here.children(recursive=True)}  # other tests' (a Dask cluster's) children
    got, pool = [], []
    with pytest.raises(atomic.Stopped):
        with atomic.stoppable():
            for r in imap_ordered(time.sleep, [0.3] * 8, workers=2):
                got.append(r)
                pool = [p for p in here.children(recursive=True) if p.pid not in before]
                _lose_a_stop(signal.SIGTERM)  # the map must raise it at its next wait
    assert len(got) == 1, got
    assert len(pool) >= 2, "the map ran no pool: the test proves nothing"
    _, alive = psutil.wait_procs(pool, timeout=10)
    assert not alive, f"worker processes outlived the map: {alive}"



_POOL_SCRIPT = """
import sys, time
from lfo.parallel import imap_ordered

def wait(i):
    time.sleep(60)
    return i

if __name__ == "__main__":
    for _ in imap_ordered(wait, range(4), workers=2):
        pass
"""


def test_workers_end_with_a_stage_killed_by_sigkill(tmp_path):
    """SIGKILL runs no handler in the stage: its pool's workers must still end (the kernel's
    parent-death signal), within seconds, not live on as orphans."""
    script = tmp_path / "stage.py"
    script.write_text(_POOL_SCRIPT)
    proc = subprocess.Popen([sys.executable, str(script)], env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        stage, deadline = psutil.Process(proc.pid), time.monotonic() + 30
        while len(stage.children()) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        workers = stage.children()
        assert len(workers) == 2, "the pool did not start: the test proves nothing"
        time.sleep(0.3)  # the workers are past their initializer, in their tasks
        proc.kill()
        proc.wait(timeout=10)
        _, alive = psutil.wait_procs(workers, timeout=5)
        assert not alive, f"workers outlived their killed stage: {alive}"
    finally:
        if proc.poll() is None:
            proc.kill()
        for w in locals().get("workers", []):  # a failing run must not leave its orphans behind
            try:
                w.kill()
            except psutil.NoSuchProcess:
                pass


_HALF_SENT_SCRIPT = """
import gc, os, signal, struct, sys, time
from multiprocessing.queues import SimpleQueue
from lfo.parallel import imap_ordered

def half_sent(i):
    # what a worker killed mid-send leaves: a result message's header and part of its body
    queue = next(o for o in gc.get_objects() if isinstance(o, SimpleQueue))  # the pool's result queue
    os.write(queue._writer.fileno(), struct.pack("!i", 1 << 20) + b"part of a result")
    time.sleep(60)

def stop(signum, frame):
    raise KeyboardInterrupt

if __name__ == "__main__":
    signal.signal(signal.SIGALRM, stop)
    signal.alarm(2)  # the stop, while the pool's manager thread reads the half-sent result
    try:
        list(imap_ordered(half_sent, range(2), workers=2))
    except KeyboardInterrupt:
        print("ended")
"""


def test_a_stop_while_a_worker_is_half_way_through_a_result_does_not_hang(tmp_path):
    """The Ctrl-C hang: the stop kills the workers, one of which was sending a result; the
    pool's manager thread waited for the rest of that message forever, and the stage in its
    shutdown.  The map must end and the process exit."""
    script = tmp_path / "stage.py"
    script.write_text(_HALF_SENT_SCRIPT)
    try:
        out = subprocess.run([sys.executable, str(script)], env={**os.environ, "PYTHONPATH": str(ROOT)},
                             capture_output=True, text=True, timeout=40)
    except subprocess.TimeoutExpired:
        pytest.fail("the stopped map hung on the half-sent result")
    assert out.stdout.strip() == "ended" and out.returncode == 0, out.stderr
