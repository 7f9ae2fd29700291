"""Linear models of the paper, built from the (nominal or true) physical parameters."""
