"""The node executables' ``main()`` (``xy_tune_common.node_runner.spin_node``), run as processes.

A shutdown of the context from elsewhere can come at any point, also between two rcl calls of a
running callback; the callback's next call then fails. The process must exit 0 then, and still
fail on any error of a callback while the context is up. (SIGINT and SIGTERM no longer shut the
context down: they ask the node to stop, test_reliability_processes.py.)
"""

import subprocess
import sys
import textwrap

import pytest

NODE_SCRIPT = textwrap.dedent('''
    import sys

    import rclpy
    from rclpy.node import Node

    from xy_tune_common.node_runner import spin_node

    SHUT_DOWN_FIRST = sys.argv[1] == 'shutdown'


    class CallbackNode(Node):
        def __init__(self):
            super().__init__('callback_node')
            self.create_timer(0.01, self._on_timer)

        def _on_timer(self):
            if SHUT_DOWN_FIRST:
                # What an external shutdown does between two calls of this callback.
                rclpy.shutdown(context=self.context)
                self.get_subscriptions_info_by_topic('/any')
            else:
                raise RuntimeError('a fault of the callback')


    spin_node(CallbackNode, sys.argv[:1])
''')


@pytest.mark.parametrize('case, returncode', [('shutdown', 0), ('fault', 1)])
def test_a_callback_cut_by_shutdown_exits_0_and_a_fault_does_not(case, returncode, tmp_path):
    script = tmp_path / 'node.py'
    script.write_text(NODE_SCRIPT)
    process = subprocess.run([sys.executable, str(script), case], capture_output=True,
                             text=True, timeout=60)
    assert process.returncode == returncode, process.stdout + process.stderr
    if case == 'fault':
        assert 'RuntimeError: a fault of the callback' in process.stderr
