"""core.parallel.thread_map, and the paths that use it give the numbers of their one-thread form."""
import threading

import numpy as np
import pytest

from addon.core import parallel
from addon.core.readers import read_take


def test_thread_map_keeps_the_order_uses_threads_and_raises_the_first_error(monkeypatch):
    monkeypatch.setattr(parallel.os, "cpu_count", lambda: 2)
    seen = set()

    def work(i):
        seen.add(threading.current_thread().name)
        return i * i

    assert parallel.thread_map(work, range(50)) == [i * i for i in range(50)]
    assert any(name.startswith("sparsepose") for name in seen)
    seen.clear()
    assert parallel.thread_map(work, range(5), frames=parallel.FROM_FRAMES - 1) == [0, 1, 4, 9, 16]
    assert seen == {threading.current_thread().name}

    def bad(i):
        if i == 3:
            raise ValueError("item 3")
        return i

    with pytest.raises(ValueError, match="item 3"):
        parallel.thread_map(bad, range(8))


def test_the_threaded_reader_and_retarget_are_bit_identical_to_the_serial_ones(shared_data, monkeypatch):
    path = shared_data / "cmu_iclone" / "001" / "001_01.bvh"
    monkeypatch.setattr(parallel, "FROM_FRAMES", 10**9)
    serial = read_take(path)
    monkeypatch.setattr(parallel, "FROM_FRAMES", 1)
    monkeypatch.setattr(parallel.os, "cpu_count", lambda: 4)
    threaded = read_take(path)
    for a, b in ((serial.segment_quats, threaded.segment_quats), (serial.offsets_m, threaded.offsets_m),
                 (serial.root_pos_m, threaded.root_pos_m)):
        np.testing.assert_array_equal(a, b)


def test_background_gives_the_result_or_the_error_of_its_function(monkeypatch):
    monkeypatch.setattr(parallel.os, "cpu_count", lambda: 2)
    assert parallel.background(sum, [1, 2, 3]).result() == 6
    assert parallel.background(sum, [1, 2], frames=10).result() == 3  # a short take: here and now
    with pytest.raises(ZeroDivisionError):
        parallel.background(lambda: 1 / 0).result()


def test_a_long_take_runs_on_a_threaded_session_with_the_same_numbers(monkeypatch):
    from addon.core.network import Model
    from scripts.devkit import synthetic

    model = Model.load()
    sensors, valid = synthetic.walking_take(30.0).sensors()  # 1,800 frames
    one = model.predict(sensors, valid)
    assert model._threaded is None  # a short take: the stream's one-thread session
    monkeypatch.setattr(parallel, "FROM_FRAMES", 100)
    monkeypatch.setattr(parallel.os, "cpu_count", lambda: 2)
    threaded = model.predict(sensors, valid)
    assert model._threaded is not None and model._threaded is not model.session
    np.testing.assert_array_equal(threaded.rel_quats, one.rel_quats)
    np.testing.assert_array_equal(threaded.variance, one.variance)
