"""stochsynth.cli"""
