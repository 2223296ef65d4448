"""wingdigitizer.media"""
