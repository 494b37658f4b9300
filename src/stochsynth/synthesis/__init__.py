"""stochsynth.synthesis"""
