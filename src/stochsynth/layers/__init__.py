"""stochsynth.layers"""
