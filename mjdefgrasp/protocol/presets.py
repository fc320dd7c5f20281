"""The named batteries: the paper's values, or the reference code's where the two differ
(PROTOCOL.md). One place for both the squeeze/pickup settings and the dynamic tests' ramps."""

from __future__ import annotations

from mjdefgrasp.errors import InputError
from mjdefgrasp.protocol.config import ProtocolConfig
from mjdefgrasp.protocol.dynamic import DynamicConfig

NAMES = ("paper", "reference")


def battery(name: str) -> tuple[ProtocolConfig, DynamicConfig]:
  """(protocol, dynamic-test settings) of the preset `name`, "paper" or "reference"."""
  if name == "paper":
    return ProtocolConfig(), DynamicConfig()
  if name == "reference":
    return ProtocolConfig.reference(), DynamicConfig.reference()
  raise InputError(f"the protocol preset must be 'paper' or 'reference', got {name!r}")
