"""Path-tracking control laws for the STING probe tip, each with a Drake LeafSystem wrapper."""
