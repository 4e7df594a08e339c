"""multisinter.fem: the scikit-fem axisymmetric die model of the specimen."""
