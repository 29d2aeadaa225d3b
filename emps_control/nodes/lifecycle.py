"""The ROS 2 lifecycle of the managed nodes (plant_sim, controller)."""

from __future__ import annotations

from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn


class ManagedNode(LifecycleNode):
    """A node managed by the ROS 2 lifecycle, as ros2_control's controllers and nav2's nodes.

    A subclass declares its parameters in ``__init__`` (they can be read and set while it is
    unconfigured) and ends it with :meth:`autoactivate`; :meth:`configure` builds the rest
    (an error fails the transition, logged; at start it is a ``startup_error`` with the
    message of a ``configure_errors`` one, else raised as it is), :meth:`activate`
    and :meth:`deactivate` say what being active means, :meth:`cleanup` drops what configure
    built. Cleanup and shutdown destroy every publisher, subscription, service, client and
    timer created since configure began, so a configure after a cleanup starts afresh.
    """

    configure_errors: tuple = ()
    startup_error: type[Exception] = RuntimeError

    def __init__(self, node_name: str, **kwargs):
        super().__init__(node_name, **kwargs)
        self.configure_error: Exception | None = None
        self._baseline: dict | None = None

    def autoactivate(self) -> None:
        """Configure and activate now if the ``autoactivate`` parameter is true.

        A failed configure is then a start-up error: its exception is raised.
        """
        if not self.get_parameter("autoactivate").value:
            self.get_logger().info("unconfigured: waiting for `ros2 lifecycle set`")
            return
        if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            error = self.configure_error
            if isinstance(error, self.configure_errors):
                raise self.startup_error(str(error)) from None
            raise error or RuntimeError("configure failed")
        if self.trigger_activate() != TransitionCallbackReturn.SUCCESS:
            raise RuntimeError("activate failed")

    def configure(self) -> None:
        """Build what the node needs to run (load, design, endpoints)."""

    def activate(self) -> None:
        """Start acting (stepping, commanding)."""

    def deactivate(self) -> None:
        """Stop acting: zero torque."""

    def cleanup(self) -> None:
        """Drop what :meth:`configure` built (the endpoints are destroyed afterwards)."""

    def destroy_node(self) -> None:
        """Destroy the node, then its lifecycle state machine.

        The state machine holds the node's handle: without this the node would stay in the
        graph until the process ends (rclpy 7.1 does not destroy it).
        """
        super().destroy_node()
        self._state_machine.destroy_when_not_in_use()

    def _entities(self) -> dict:
        return {"publisher": set(self.publishers), "subscription": set(self.subscriptions),
                "service": set(self.services), "client": set(self.clients),
                "timer": set(self.timers)}

    def _destroy_configured(self) -> None:
        if self._baseline is None:
            return
        for kind, entities in self._entities().items():
            destroy = getattr(self, f"destroy_{kind}")
            for entity in entities - self._baseline[kind]:
                destroy(entity)
        self._baseline = None

    def on_configure(self, state) -> TransitionCallbackReturn:
        """Run :meth:`configure`; on a ``configure_errors`` error undo it and fail."""
        self._baseline = self._entities()
        self.configure_error = None
        try:
            self.configure()
        except Exception as exc:  # logged and kept: rclpy would swallow it without a word
            self.configure_error = exc
            self._destroy_configured()
            self.get_logger().error(f"configure failed: {type(exc).__name__}: {exc}")
            return TransitionCallbackReturn.FAILURE
        self.get_logger().info("configured")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state) -> TransitionCallbackReturn:
        """Run :meth:`activate` (and activate lifecycle publishers, if any)."""
        self.activate()
        return super().on_activate(state)

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        """Run :meth:`deactivate`."""
        self.deactivate()
        self.get_logger().info("deactivated")
        return super().on_deactivate(state)

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        """Run :meth:`cleanup`, then destroy the endpoints configure created."""
        self.cleanup()
        self._destroy_configured()
        self.get_logger().info("cleaned up: unconfigured")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        """Deactivate and clean up from whatever state the node is in."""
        if state.label == "active":
            self.deactivate()
        if state.label in ("active", "inactive"):
            self.cleanup()
            self._destroy_configured()
        return TransitionCallbackReturn.SUCCESS
