"""keep_message_buffers: large message buffers stop costing fresh pages (counted, not timed)."""
import subprocess
import sys

import pytest

# A camera frame's life in a receiving node, three 230 kB buffers made and freed per message,
# in a worker thread as in FastDDS; prints the page faults per message.
PROBE = '''
import resource, sys, threading
from ballplate_common.rosutil import keep_message_buffers
if sys.argv[1] == 'keep' and not keep_message_buffers():
    print('unsupported'); raise SystemExit
def messages():
    for _ in range(100):
        a = bytearray(230_400); b = bytes(a); c = bytearray(b); del a, b, c
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
worker = threading.Thread(target=messages); worker.start(); worker.join()
print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 100)
'''


def faults_per_message(policy: str) -> str:
    return subprocess.run([sys.executable, '-c', PROBE, policy], capture_output=True, text=True,
                          check=True).stdout.strip()


def test_kept_buffers_take_no_fresh_pages_per_message():
    kept = faults_per_message('keep')
    if kept == 'unsupported':
        pytest.skip('libc without mallopt (not glibc)')
    # 3 x 57 pages would be touched afresh per message if every buffer were newly mapped
    assert float(kept) < 5
    # and glibc's default does map them afresh here, or the test would show nothing
    assert float(faults_per_message('default')) > 50
