"""A raw subscription that no executor takes from: the recorder's take thread does."""

from __future__ import annotations

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.type_support import check_is_valid_msg_type


class RawSubscription:
    """A raw subscription of the recorder node that no executor sees: the take thread takes it.

    Made with rclpy's ``_rclpy.Subscription`` (what ``Node.create_subscription`` makes inside)
    and not registered with the node, so the EventsExecutor, which takes the messages of every
    subscription a node lists, leaves it alone; in the graph it is the node's, as with
    ``ros2 bag record``. The topic name resolves and remaps as for ``create_subscription``.
    """

    def __init__(self, node: Node, msg_type, topic: str, qos: QoSProfile):
        self.msg_type = msg_type
        check_is_valid_msg_type(msg_type)   # also loads the type support, as rclpy does
        with node.handle:
            self.handle = _rclpy.Subscription(node.handle, msg_type, topic,
                                              qos.get_c_qos_profile())

    def get_publisher_count(self) -> int:
        """Return the number of matched publishers."""
        return self.handle.get_publisher_count()

    def destroy(self) -> None:
        """Destroy it (before its node)."""
        self.handle.destroy_when_not_in_use()
