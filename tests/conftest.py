import faulthandler
import os
import sys
import threading

import pytest

os.environ.setdefault("JAX_PLATFORMS", "cpu")
sys.path.insert(0, os.path.dirname(__file__))

import hifoojax  # noqa: E402,F401  (x64 before any test builds arrays)

#: A test that runs longer than this (seconds) is taken for a hang: its name and
#: every thread's Python stack are printed and the run exits with status 1,
#: instead of CI waiting out its own limit with no clue.  (No dependency: a timer
#: thread, which runs while the main thread waits in native code without the GIL,
#: backed by faulthandler's C watchdog a minute later in case the GIL is held.)
TEST_TIMEOUT = float(os.environ.get("HIFOOJAX_TEST_TIMEOUT", "900"))


@pytest.fixture(autouse=True)
def _hang_watchdog(request):
    capture = request.config.pluginmanager.getplugin("capturemanager")

    def expire():
        if capture is not None:
            capture.suspend_global_capture(in_=False)  # so the report reaches the terminal
        sys.stderr.write(f"\n\nHANG: {request.node.nodeid} ran longer than {TEST_TIMEOUT:g} s; stacks:\n")
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        sys.stderr.flush()
        os._exit(1)

    timer = threading.Timer(TEST_TIMEOUT, expire)
    timer.daemon = True
    timer.start()
    faulthandler.dump_traceback_later(TEST_TIMEOUT + 60, exit=True)
    try:
        yield
    finally:
        timer.cancel()
        faulthandler.cancel_dump_traceback_later()


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Each test module compiles its own programs; drop them afterwards.

    Every XLA:CPU program holds hundreds of memory mappings until it is
    released, and the suite as a whole would exceed ``vm.max_map_count``
    (65530): the process then dies with SIGSEGV inside a later compile.
    """
    yield
    hifoojax.clear_caches()
