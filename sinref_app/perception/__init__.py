"""Perception without ground truth: class-agnostic instance proposals, identification from single
references, and :func:`find_objects`, the one call that finds every onboarded object in a frame."""

from sinref_app.perception.find import FindResult, FoundObject, find_objects
from sinref_app.perception.identify import Identification, IdentifyConfig, identify, reference_signature
from sinref_app.perception.proposals import InstanceProposal, ProposalConfig, mask_iou, propose_instances

__all__ = [
    "FindResult", "FoundObject", "find_objects", "Identification", "IdentifyConfig", "identify",
    "reference_signature", "InstanceProposal", "ProposalConfig", "mask_iou", "propose_instances",
]
