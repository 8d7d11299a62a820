"""The conftest's check that every test ends what it started finds what is left."""

import threading

from conftest import left_running


def test_a_thread_left_running_is_found():
    before = set(threading.enumerate())
    stop = threading.Event()
    t = threading.Thread(target=stop.wait, name="forgotten-worker")
    t.start()
    try:
        assert "forgotten-worker" in left_running(before, grace=0.2)
    finally:
        stop.set()
        t.join()
    assert left_running(before, grace=0.2) is None


def test_a_window_left_open_with_a_timer_is_found(qtbot):
    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QWidget
    before = set(threading.enumerate())
    w = QWidget()
    qtbot.addWidget(w)
    timer = QTimer(w)
    timer.setObjectName("poll")
    timer.start(1000)
    w.show()
    assert "poll" in left_running(before, grace=0)
    w.close()
    assert left_running(before, grace=0) is None
