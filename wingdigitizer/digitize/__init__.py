"""wingdigitizer.digitize"""
