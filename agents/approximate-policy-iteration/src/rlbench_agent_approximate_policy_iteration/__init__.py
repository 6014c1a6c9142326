"""Approximate policy iteration (thesis ch. 7, PSDP's comparison): rollouts from exploration
starts estimate Q of the current policy under the reset model, a tabular or radial-basis fit
generalises it, and the policy improves greedily on the fit."""
