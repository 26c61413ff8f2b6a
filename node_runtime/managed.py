"""Managed (lifecycle) nodes: the `autostart` convention and transitions that say why they failed.

A `ManagedNode` is an `rclpy.lifecycle.LifecycleNode` whose subclass implements `_configure` (load what
the node needs; raise ValueError/OSError with a clear message), `_activate` (create its subscriptions and
publishers: only an active node is seen on the graph), `_deactivate` (destroy them) and `_cleanup` (drop
what configure loaded). Transitions arrive by `ros2 lifecycle set <node> configure|activate|...` (the
node's `change_state` service) or, with the `autostart` parameter (default true), configure and
activate run at construction, so a node started by hand with `ros2 run` and nothing else comes up active.
A failed autostart configure raises its error (the node process exits with code 2 and the message).
"""
from __future__ import annotations

from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

AUTOSTART_DOC = ("Configure and activate at start (true), or wait in 'unconfigured' for a lifecycle manager "
                 "or `ros2 lifecycle set` (false).")


class ManagedNode(LifecycleNode):
    """Lifecycle transitions mapped onto `_configure`, `_activate`, `_deactivate`, `_cleanup`."""

    start_errors: tuple[type[Exception], ...] = (ValueError, OSError, TypeError, KeyError)

    def __init__(self, name: str, **kwargs):
        super().__init__(name, **kwargs)
        self.configure_error: str | None = None
        """Why the last configure failed (None after a success)."""
        self.active = False

    # the transitions, as rclpy calls them ------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._configure()
        except self.start_errors as e:
            self.configure_error = str(e)
            self.get_logger().error(f"configure failed: {e}")
            return TransitionCallbackReturn.FAILURE
        self.configure_error = None
        self._lifecycle_changed("inactive")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._activate()
        self.active = True
        self._lifecycle_changed("active")
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self._deactivate()
        self._lifecycle_changed("inactive")
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._cleanup()
        self._lifecycle_changed("unconfigured")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.active:
            self.active = False
            self._deactivate()
        if state.label != "unconfigured":
            self._cleanup()
        self._lifecycle_changed("finalized")
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.get_logger().error(f"error in a transition from {state.label}: back to unconfigured")
        if self.active:
            self.active = False
            self._deactivate()
        self._cleanup()
        self._lifecycle_changed("unconfigured")
        return TransitionCallbackReturn.SUCCESS

    def autostart(self) -> None:
        """With `autostart` true: configure (raising its error on failure) and activate."""
        if not self.get_parameter("autostart").value:
            self.get_logger().info(f"unconfigured; waiting for `ros2 lifecycle set {self.get_fully_qualified_name()} "
                                   "configure` (autostart:=false)")
            return
        if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise ValueError(self.configure_error or "configure failed")
        self.trigger_activate()

    def _lifecycle_changed(self, label: str) -> None:
        """Hook: the state the node is now in (e.g. to report it on /diagnostics)."""

    # what a node implements ---------------------------------------------------------------------
    def _configure(self) -> None:
        raise NotImplementedError

    def _activate(self) -> None:
        raise NotImplementedError

    def _deactivate(self) -> None:
        raise NotImplementedError

    def _cleanup(self) -> None:
        raise NotImplementedError
