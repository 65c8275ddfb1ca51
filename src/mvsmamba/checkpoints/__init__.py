"""Checkpoints: reading and recognising files (:mod:`.files`), the record of the network every native checkpoint
carries (:mod:`.records`) and the digest of its content checked whenever one is read (:mod:`.digest`), loading
native ones (:mod:`.native`) and the authors' release (:mod:`.official`), and the checkpoint ``ckpt_path=last``
resumes (:mod:`.resume`).

Command line (:mod:`mvsmamba.tools.checkpoints`)::

    mvsmamba-checkpoints convert OFFICIAL.ckpt NATIVE.ckpt
    mvsmamba-checkpoints inspect X.ckpt
"""
from mvsmamba.checkpoints.files import CheckpointError, checkpoint_kind, read_checkpoint
from mvsmamba.checkpoints.native import check_resumable, load_checkpoint_weights, load_network
from mvsmamba.checkpoints.official import (KEY_RULES, RELEASE_AGGREGATION, RELEASE_NETWORK, build_release_net,
                                           convert_official, load_official, official_state_dict,
                                           official_to_native, restore_network_switches, to_official)
from mvsmamba.checkpoints.records import RECORD_KEY, build_network, network_of
from mvsmamba.checkpoints.resume import find_resume_checkpoint

__all__ = ["CheckpointError", "KEY_RULES", "RECORD_KEY", "RELEASE_AGGREGATION", "RELEASE_NETWORK", "build_network",
           "build_release_net", "check_resumable", "checkpoint_kind", "convert_official", "find_resume_checkpoint",
           "load_checkpoint_weights",
           "load_network", "load_official", "network_of", "official_state_dict", "official_to_native",
           "read_checkpoint", "restore_network_switches", "to_official"]
