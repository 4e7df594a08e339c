"""multisinter.homogenization: from RVE runs to the continuum (stress averaging,
identification, constitutive tables, material points)."""

if (
    __name__ != "multisinter.homogenization"
):  # imported as a top-level "homogenization" from a source tree
    raise ImportError(
        "this package is multisinter.homogenization: import multisinter.homogenization "
        "(pip install -e . installs the namespace)"
    )
