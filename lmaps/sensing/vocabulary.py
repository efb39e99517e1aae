"""What each local sensor can tell apart, read from a recording's contact-state labels.

A recording's label topic (e.g. ``/contact_state``) or intervals CSV usually names the
*contact states* of the tool: ``off`` (miller off), ``air``, ``bone``, ``dura`` — the force
classifier's classes. The audio classifier cannot learn those: a miller that is off is
silent whether the tool touches anything or not, and milling in dura sounds like milling in
air. Trained on them, its classes would also miss the fusion's audio mapping
(:data:`lmaps.sensing.fusion.AUDIO_TO_MAP`). So audio trains on the classes the contact
states imply (the derivation of the synthetic ``audio_state`` channel, docs/synthetic-data.md,
without ``resonance``, which a contact-state label does not record):

==============  ===========  ==================================================
contact state   audio class  why
==============  ===========  ==================================================
``off``         ``motion``   miller off: only the robot's motion is heard
``air``         ``milling``  milling noise without contact
``dura``        ``milling``  audio cannot tell dura from air
``bone``        ``bone``
==============  ===========  ==================================================
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = ["CONTACT_STATES", "CONTACT_TO_AUDIO", "audio_classes_for"]

#: the contact-state label names (the synthetic ``force_state`` channel and label topic)
CONTACT_STATES: tuple[str, ...] = ("off", "air", "bone", "dura")
#: contact state -> the audio class it implies
CONTACT_TO_AUDIO: dict[str, str] = {"off": "motion", "air": "milling", "dura": "milling", "bone": "bone"}


def audio_classes_for(names: Iterable[str]) -> dict[str, str]:
    """The renaming that turns contact-state labels into audio classes, or ``{}``.

    Only label sets made of contact states (and holding one that audio hears differently:
    ``off``, ``air`` or ``dura``) are renamed; any other vocabulary is taken as the user's
    own audio classes. Identity entries (``bone``) are left out.
    """
    used = set(names) - {"unknown"}
    if not used or not used <= set(CONTACT_STATES) or not used & {"off", "air", "dura"}:
        return {}
    return {n: CONTACT_TO_AUDIO[n] for n in CONTACT_STATES if n in used and CONTACT_TO_AUDIO[n] != n}
