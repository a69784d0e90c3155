"""The 16 settings of the toy pick-and-place benchmark (paper.md 4.1 and E.1, one for one).

A setting is a plain, frozen description (:class:`SettingSpec`) of how episodes are randomised and
how observations are corrupted; ``worldmodels.toy.make_world(name)`` turns it into a ``ToyWorld``
pytree whose array leaves carry these numbers, so every setting runs through one compiled program.
The policy never sees the setting: it only sees ``ToyWorld.observe(state)``.

Each shift is defined from its description in paper.md E.1, not tuned on results:

vision (perception changes, dynamics unchanged)
  unseen_table            table appearance drawn from 5 held-out appearances (training: 16).
  dynamic_texture_weak    at every observation one of 16 texture vectors is mixed into the
  dynamic_texture_strong  appearance features of the manipulated entities (objects):
                          f' = (1 - lam) f + lam * texture, lam = 0.3 / 0.5.
  dynamic_noise_weak      at every observation one of 16 noise patterns n is mixed into the whole
  dynamic_noise_strong    visual observation: x' = x + lam * a * n, lam = 0.3 / 0.5, where a is the
                          per-feature perception scale (positions 0.05 table units, flags and
                          appearance features 1.0; the instruction is language and is left alone).
semantic
  unseen_objects          target object drawn from 9 held-out objects (training: 16).
  unseen_receptacles      target receptacle drawn from 16 held-out receptacles (training: the plate).
  unseen_instruction      instruction phrased with one of 16 held-out phrasings (training: 16).
  multi_object_seen       a second object (both drawn from the 16 training objects); the
                          instruction names the target; which slot holds the target is random.
  multi_object_unseen     as above with both objects drawn from the 9 held-out objects.
  distractive_receptacle  a second, held-out receptacle next to the plate; the plate stays the target.
  multi_receptacle_unseen two held-out receptacles; the instruction names the target one; its slot
                          is random.
execution
  unseen_position         object and receptacle placed in the 1.5x enlarged regions but outside
                          the training rectangles.
  unseen_robot_init       gripper starts anywhere on the table, closed with probability 1/2
                          (training: near the home pose, open).
  mid_episode_reposition  the target object is moved to a fresh position in the training object
                          region at low-level step 5 (dropped if held).
"""
from __future__ import annotations

import dataclasses
from collections import OrderedDict


@dataclasses.dataclass(frozen=True)
class SettingSpec:
    """How one setting randomises an episode and corrupts observations (all plain Python values).

    Index ranges ``(lo, hi)`` are half-open ranges into the world's fixed identity tables
    (``worldmodels.toy``: objects 0-15 seen, 16-24 held out; receptacles 0 = plate, 1-16 held
    out; tables 0-15 seen, 16-20 held out; phrasings 0-15 seen, 16-31 held out).
    """

    axis: str
    description: str
    num_objects: int = 1                      # 1 or 2 objects on the table
    object_range: tuple[int, int] = (0, 16)   # identities of the target (and distractor) object
    num_receptacles: int = 1                  # 1 or 2 receptacles
    target_receptacle_range: tuple[int, int] = (0, 1)
    distractor_receptacle_range: tuple[int, int] = (1, 17)
    random_target_slot: bool = False          # target object/receptacle in a random slot (else slot 0)
    table_range: tuple[int, int] = (0, 16)
    phrase_range: tuple[int, int] = (0, 16)
    texture_mix: float = 0.0                  # dynamic texture mixing coefficient (object features)
    noise_mix: float = 0.0                    # dynamic noise mixing coefficient (whole observation)
    position_scale: float = 1.0               # >1: placement in the enlarged region, outside training
    robot_init_random: bool = False           # gripper anywhere on the table, maybe closed
    reposition_step: int = -1                 # low-level step at which the target moves (-1: never)


_VISION = "vision"
_SEMANTIC = "semantic"
_EXECUTION = "execution"

SETTINGS: "OrderedDict[str, SettingSpec]" = OrderedDict(
    [
        ("training", SettingSpec("training", "16 objects, 16 tables, the plate, 16 phrasings, training region")),
        ("unseen_table", SettingSpec(_VISION, "5 held-out table appearances", table_range=(16, 21))),
        ("dynamic_texture_weak", SettingSpec(_VISION, "texture mixed into object features, lam=0.3", texture_mix=0.3)),
        ("dynamic_texture_strong", SettingSpec(_VISION, "texture mixed into object features, lam=0.5", texture_mix=0.5)),
        ("dynamic_noise_weak", SettingSpec(_VISION, "noise mixed into the whole observation, lam=0.3", noise_mix=0.3)),
        ("dynamic_noise_strong", SettingSpec(_VISION, "noise mixed into the whole observation, lam=0.5", noise_mix=0.5)),
        ("unseen_objects", SettingSpec(_SEMANTIC, "9 held-out objects", object_range=(16, 25))),
        ("unseen_receptacles", SettingSpec(_SEMANTIC, "16 held-out receptacles", target_receptacle_range=(1, 17))),
        ("unseen_instruction", SettingSpec(_SEMANTIC, "16 held-out phrasings", phrase_range=(16, 32))),
        ("multi_object_seen", SettingSpec(_SEMANTIC, "two seen objects, target named", num_objects=2, random_target_slot=True)),
        (
            "multi_object_unseen",
            SettingSpec(_SEMANTIC, "two held-out objects, target named", num_objects=2, object_range=(16, 25), random_target_slot=True),
        ),
        (
            "distractive_receptacle",
            SettingSpec(_SEMANTIC, "a held-out receptacle beside the plate", num_receptacles=2),
        ),
        (
            "multi_receptacle_unseen",
            SettingSpec(
                _SEMANTIC,
                "two held-out receptacles, target named",
                num_receptacles=2,
                target_receptacle_range=(1, 17),
                random_target_slot=True,
            ),
        ),
        ("unseen_position", SettingSpec(_EXECUTION, "placement in the 1.5x region outside the training rectangles", position_scale=1.5)),
        ("unseen_robot_init", SettingSpec(_EXECUTION, "gripper anywhere, open or closed", robot_init_random=True)),
        ("mid_episode_reposition", SettingSpec(_EXECUTION, "target object moved at step 5", reposition_step=5)),
    ]
)

AXES: dict[str, list[str]] = {
    "training": ["training"],
    _VISION: [n for n, s in SETTINGS.items() if s.axis == _VISION],
    _SEMANTIC: [n for n, s in SETTINGS.items() if s.axis == _SEMANTIC],
    _EXECUTION: [n for n, s in SETTINGS.items() if s.axis == _EXECUTION],
}


def get_setting(setting: str) -> SettingSpec:
    """The spec of ``setting``; ValueError naming ``setting`` for an unknown name."""
    if not isinstance(setting, str) or setting not in SETTINGS:
        raise ValueError(f"setting: unknown toy setting {setting!r}; expected one of {list(SETTINGS)}")
    return SETTINGS[setting]
