"""wingdigitizer.gui"""
