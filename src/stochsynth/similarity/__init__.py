"""stochsynth.similarity"""
