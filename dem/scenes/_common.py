"""Helpers shared by the scene modules: provenance attributes and progress bars."""
from __future__ import annotations

from ..material import Material
from ..simulation import ContactModel
from ..versions import library_versions

VERSION = "0.1.0"


def _progress(total, desc, enabled):
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        return None
    return tqdm(total=total, desc=desc, disable=None if enabled else True, leave=False)


def _provenance(scene, material: Material, contact: ContactModel, **extra):
    attrs = {"scene": scene, "multisinter_version": VERSION, "elastic_model": contact.elastic,
             "friction": contact.friction, "damping_ratio": contact.damping_ratio,
             "rotation": int(bool(contact.rotation))}
    attrs.update(material.as_attrs())
    attrs.update(library_versions())
    for k, v in extra.items():
        attrs[k] = v if not isinstance(v, bool) else int(v)
    return attrs
