"""PettingZoo and POGEMA interop."""
