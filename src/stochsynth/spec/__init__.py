"""stochsynth.spec"""
