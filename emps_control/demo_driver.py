"""The demo's own rclpy node: calls the nodes' services and watches the graph and the loop."""

from __future__ import annotations

import time

from .demo_trace import diagnostic_values

SERVICE_TIMEOUT = 10.0


class DemoError(RuntimeError):
    """A run failed; the message is meant for the user."""


class Driver:
    """An rclpy node in this process that calls the nodes' services and watches the graph."""

    def __init__(self, domain_id: int):
        import rclpy
        from sensor_msgs.msg import JointState

        from .nodes.process import client_node
        from .nodes.qos import LOOP_READ_QOS, STATE_QOS
        from .nodes.stamps import ns_of

        self._rclpy = rclpy
        self.context, self.node, self.executor = client_node("emps_demo", domain_id)
        self.last_stamp_ns = -1
        self._await_reset = False
        self.node.create_subscription(
            JointState, "measurement", lambda msg: self._on_measurement(ns_of(msg.header.stamp)),
            LOOP_READ_QOS)
        self.last_command_ns = -1
        self.node.create_subscription(
            JointState, "command",
            lambda msg: setattr(self, "last_command_ns", ns_of(msg.header.stamp)), LOOP_READ_QOS)
        from diagnostic_msgs.msg import DiagnosticArray

        self.profile_state = ""
        self.profile_start_time = None      # s of sim time, of the profile now running
        self.node.create_subscription(DiagnosticArray, "profile_state", self._on_profile_state,
                                      STATE_QOS)
        self.plant_state: dict[str, str] = {}
        self.node.create_subscription(
            DiagnosticArray, "plant_state",
            lambda msg: setattr(self, "plant_state", diagnostic_values(msg)), STATE_QOS)
        self._clients = {}

    def _on_profile_state(self, msg) -> None:
        values = diagnostic_values(msg)
        self.profile_state = values.get("state", "")
        if "start_time" in values:
            self.profile_start_time = float(values["start_time"])

    def _on_measurement(self, stamp: int) -> None:
        if self._await_reset and stamp != 0:
            return      # the last run's tail, still on its way
        self._await_reset = False
        self.last_stamp_ns = stamp

    def new_run(self) -> None:
        """Forget the last run's samples: follow the measurements from sample 0 on."""
        self.last_stamp_ns = -1
        self._await_reset = True

    def spin(self, seconds: float = 0.05) -> None:
        """Process callbacks for about ``seconds``."""
        deadline = time.monotonic() + seconds
        while True:
            self.executor.spin_once(timeout_sec=max(0.0, min(0.02, deadline - time.monotonic())))
            if time.monotonic() >= deadline:
                return

    def client(self, srv_type, name: str):
        """Return a (cached) service client of ``name``."""
        if name not in self._clients:
            self._clients[name] = self.node.create_client(srv_type, name)
        return self._clients[name]

    def call(self, srv_type, name: str, request=None, timeout: float = SERVICE_TIMEOUT):
        """Call a service and return its response; raise DemoError on timeout."""
        client = self.client(srv_type, name)
        deadline = time.monotonic() + timeout
        while not client.service_is_ready():
            if time.monotonic() > deadline:
                raise DemoError(f"service {name} is not available")
            self.spin(0.05)
        future = client.call_async(request if request is not None else srv_type.Request())
        while not future.done():
            if time.monotonic() > deadline:
                raise DemoError(f"service {name} did not answer within {timeout:g} s")
            self.executor.spin_once(timeout_sec=0.02)
        return future.result()

    def deactivate(self, node: str, activate: bool = False) -> None:
        """Deactivate (or activate) a lifecycle node; raise DemoError if refused."""
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        request = ChangeState.Request()
        request.transition.id = (Transition.TRANSITION_ACTIVATE if activate
                                 else Transition.TRANSITION_DEACTIVATE)
        if not self.call(ChangeState, f"{node}/change_state", request).success:
            raise DemoError(f"{node}: {'activate' if activate else 'deactivate'} refused")

    def set_parameters(self, node: str, values: dict) -> None:
        """Set parameters of ``node`` as ``ros2 param set`` does; raise DemoError if refused."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        request = SetParameters.Request(parameters=[
            Parameter(name, value=value).to_parameter_msg() for name, value in values.items()])
        results = self.call(SetParameters, f"{node}/set_parameters", request).results
        refused = [f"{name}: {result.reason}" for name, result in zip(values, results)
                   if not result.successful]
        if refused:
            raise DemoError(f"{node} refused {'; '.join(refused)}")

    def trigger(self, name: str) -> str:
        """Call a std_srvs/Trigger service; raise DemoError if it reports failure."""
        from std_srvs.srv import Trigger

        response = self.call(Trigger, name)
        if not response.success:
            raise DemoError(f"{name}: {response.message}")
        return response.message

    def set_bool(self, name: str, value: bool) -> str:
        """Call a std_srvs/SetBool service; raise DemoError if it reports failure."""
        from std_srvs.srv import SetBool

        response = self.call(SetBool, name, SetBool.Request(data=value))
        if not response.success:
            raise DemoError(f"{name}({value}): {response.message}")
        return response.message

    def unmatched_by_plant(self) -> list[str]:
        """Return the plant's writers that have matched fewer readers than the graph shows here.

        The graph here can be ahead of the plant's own matching (discovery is not symmetric):
        a sample the plant sends before it has matched the recorder never reaches the bag.
        """
        from .nodes.messages import readers_key

        late = []
        for topic in PLANT_WRITERS:
            matched = self.plant_state.get(readers_key(topic))
            seen = self.node.count_subscribers(topic)
            if matched is None or int(matched) < seen:
                late.append(f"{topic} (plant: {matched} of {seen} readers)")
        return late

    def node_names(self, topic: str, kind: str) -> set[str]:
        """Names of the nodes publishing (``kind`` 'pub') or subscribing ('sub') to ``topic``."""
        infos = (self.node.get_publishers_info_by_topic(topic) if kind == "pub"
                 else self.node.get_subscriptions_info_by_topic(topic))
        return {info.node_name for info in infos}

    def close(self) -> None:
        """Destroy the node and shut the context down."""
        try:
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            self._rclpy.try_shutdown(context=self.context)


# The plant's writers whose matched readers plant_state reports.
PLANT_WRITERS = ("/measurement", "/ground_truth", "/clock")
