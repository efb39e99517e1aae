"""Synthetic recordings: a simulated milling session turned into sensor signals."""
