"""An rclpy node of this process, spun in the background: for benchmarks, tests and tools."""

from __future__ import annotations

import threading

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node


class SpinningNode:
    """An rclpy node (:attr:`node`) in its own context, spun in the background until closed."""

    def __init__(self, name: str) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = Node(name, context=self.context)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name=f"{name}_spin", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self.context.ok():
            try:
                self._executor.spin_once(timeout_sec=0.05)
            except Exception:  # raised by the shutdown unless still running
                if self.context.ok():
                    raise
                return

    def close(self) -> None:
        """Destroy the node, shut its context down and let the spinning thread end."""
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self._thread.join(timeout=5)
