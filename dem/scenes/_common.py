"""Helpers shared by the scene modules: provenance attributes and progress bars."""

from __future__ import annotations

from tqdm.auto import tqdm

from ..material import Material
from ..simulation import ContactModel
from ..versions import library_versions

VERSION = "0.1.0"


def progress_bar(total, desc, enabled):
    """A tqdm progress bar of ``total`` steps (``None``: open-ended) named ``desc``, shown when
    ``enabled`` and stderr is a terminal."""
    return tqdm(total=total, desc=desc, disable=None if enabled else True, leave=False)


def provenance(scene, material: Material, contact: ContactModel, **extra) -> dict:
    """The provenance attributes of a scene dataset.

    Parameters
    ----------
    scene : str
        The scene kind (the ``scene`` attribute that plots and tables dispatch on).
    material : dem.material.Material
    contact : dem.simulation.ContactModel
        Resolved against the material.
    **extra
        Further attributes (booleans stored as 0 / 1).

    Returns
    -------
    dict
        ``scene``, the package version, the contact model, the material fields and the library
        versions, then ``extra``.
    """
    attrs = {
        "scene": scene,
        "multisinter_version": VERSION,
        "elastic_model": contact.elastic,
        "friction": contact.friction,
        "damping_ratio": contact.damping_ratio,
        "rotation": int(bool(contact.rotation)),
    }
    attrs.update(material.as_attrs())
    attrs.update(library_versions())
    for k, v in extra.items():
        attrs[k] = v if not isinstance(v, bool) else int(v)
    return attrs
