"""Design with guarantees: the perturbation bounded, gains from the bound, chattering predicted."""
