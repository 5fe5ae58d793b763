# run `python -m sarnet_jax ARGS` with a daemon thread calling glibc's malloc_trim(0) every TRIM_S seconds
import ctypes
import os
import runpy
import sys
import threading
import time

libc = ctypes.CDLL("libc.so.6")
period = float(os.environ.get("TRIM_S", "10"))


def loop():
    while True:
        time.sleep(period)
        libc.malloc_trim(0)


threading.Thread(target=loop, daemon=True).start()
sys.argv = ["sarnet_jax", *sys.argv[1:]]
runpy.run_module("sarnet_jax", run_name="__main__", alter_sys=True)
