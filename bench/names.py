"""Display names of settings, axes and methods, in the wording of paper.md Tables A2-A5.

Unknown names fall back to a readable form of the identifier, so other worlds (ManiSkill) can reuse
the tables without registering anything here.
"""
from __future__ import annotations

SETTING_LABELS = {
    "training": "Training (IND)",
    "unseen_table": "Unseen table",
    "dynamic_texture_weak": "Dynamic texture (weak)",
    "dynamic_texture_strong": "Dynamic texture (strong)",
    "dynamic_noise_weak": "Dynamic noise (weak)",
    "dynamic_noise_strong": "Dynamic noise (strong)",
    "unseen_objects": "Unseen objects",
    "unseen_receptacles": "Unseen receptacles",
    "unseen_instruction": "Unseen instructions",
    "multi_object_seen": "Multi-object (both seen)",
    "multi_object_unseen": "Multi-object (both unseen)",
    "distractive_receptacle": "Distractive receptacle",
    "multi_receptacle_unseen": "Multi-receptacle (both unseen)",
    "unseen_position": "Unseen position (object & receptacle)",
    "unseen_robot_init": "Unseen robot init pose",
    "mid_episode_reposition": "Mid-episode object reposition",
}

# The in-distribution axis; every other axis is out-of-distribution (OOD).
TRAINING_AXIS = "training"

METHOD_LABELS = {
    "baseline": "Baseline (0.6)",
    "lt0.4": "Low temp (0.4)",
    "lt0.25": "Low temp (0.25)",
    "mh": "MH-sampling",
    "mh-alpha4": "MH-sampling (alpha 4.0)",
    "psmc": "Power-SMC",
    "psmc-adaptive": "Power-SMC (adaptive schedule)",
}


# A multi-task run (Meta-World) names a setting "task.setting" in its run folder (a folder name) and
# "task/setting" in summary.json.
TASK_SEP = "."


def folder_setting(key: str) -> str:
    """The run folder's name of a summary.json setting key: "task/setting" -> "task.setting"."""
    return key.replace("/", TASK_SEP, 1)


def _readable(name: str) -> str:
    text = name.replace("_", " ").strip()
    return text[:1].upper() + text[1:]


def setting_label(name: str) -> str:
    """'Unseen position (object & receptacle)'; a multi-task key ("push-v3.training" or "push-v3/training")
    -> 'push-v3: Training (IND)'."""
    task, sep, setting = folder_setting(name).partition(TASK_SEP)
    if sep and task and setting:
        return f"{task}: {setting_label(setting)}"
    return SETTING_LABELS.get(name, _readable(name))


def axis_label(name: str) -> str:
    """'Vision (OOD)', 'Training (IND)' as in Tables A2-A5."""
    return f"{_readable(name)} ({'IND' if name == TRAINING_AXIS else 'OOD'})"


def axis_short_label(name: str) -> str:
    """'Vision avg.' as in the first block of Tables A3-A5."""
    return f"{_readable(name)} avg."


def method_label(name: str) -> str:
    return METHOD_LABELS.get(name, name)
