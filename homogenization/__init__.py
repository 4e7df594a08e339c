"""multisinter.homogenization: from RVE runs to the continuum (stress averaging,
identification, constitutive tables, material points)."""
