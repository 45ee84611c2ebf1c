"""sting-sim: closed-loop simulation of the STING probe in Drake, and the `sting-sim` command.

Importing this package does not import Drake; only the simulation modules do.
"""
