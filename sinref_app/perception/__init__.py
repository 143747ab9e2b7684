"""Perception without ground truth: class-agnostic instance proposals, identification from single
references, and :func:`find_objects`, the one call that finds every onboarded object in a frame.

(``identify`` is not re-exported here: it would shadow the submodule of that name.)"""

from sinref_app.perception.find import FindResult, FoundObject, find_objects
from sinref_app.perception.identify import Identification, IdentifyConfig, reference_signature
from sinref_app.perception.proposals import InstanceProposal, ProposalConfig, mask_iou, propose_instances

__all__ = [
    "FindResult", "FoundObject", "find_objects", "Identification", "IdentifyConfig",
    "reference_signature", "InstanceProposal", "ProposalConfig", "mask_iou", "propose_instances",
]
