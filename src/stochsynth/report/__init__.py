"""stochsynth.report"""
