"""What a service request does to the friction model's switches, in words (no rclpy here).

Why apart from the node: the refusal rules (nothing configured, nothing to adapt while the
model is disabled) and the ``before -> after`` answers are what a user reads back, so they are
unit-tested without a graph (test/test_controller_loop.py); the node only answers.
"""

from __future__ import annotations

UNCONFIGURED = "unconfigured: `ros2 lifecycle set controller configure` first"


def _word(value: bool) -> str:
    return "true" if value else "false"


def switch(fm, name: str, value: bool, set_parameter) -> tuple[bool, str]:
    """Set switch ``name`` (``enable`` or ``adapt``) of friction model ``fm`` (None: none).

    ``set_parameter(value)`` sets the node parameter ``friction_model.<name>`` (its on-set
    validation applies it to ``fm``) and returns '' or why it was refused. Returns (success,
    the service's message).
    """
    if fm is None:
        return False, UNCONFIGURED
    before = bool(getattr(fm, name))
    if name == "adapt" and value and not fm.enable:
        return False, ("adapt unchanged (false): the friction model is disabled (enable false), "
                       "there is nothing to adapt; set_enable first")
    reason = set_parameter(bool(value))
    if reason:
        return False, f"{name} unchanged ({_word(before)}): {reason}"
    return True, f"{name}: {_word(before)} -> {_word(bool(getattr(fm, name)))}"


def reset_breakaway(fm) -> tuple[bool, str]:
    """Put ``M_S+-`` of ``fm`` (None: none) back to their initial values; say what changed."""
    if fm is None:
        return False, UNCONFIGURED
    before = (fm.ms_pos, fm.ms_neg)
    fm.reset(keep_adapted=False)
    return True, (f"M_S+ {before[0]!r} -> {fm.ms_pos!r} N m, M_S- {before[1]!r} -> "
                  f"{fm.ms_neg!r} N m, adaptation filter cleared")
