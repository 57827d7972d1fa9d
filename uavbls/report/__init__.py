"""Reporting: analysis of the results store, tables, figures and the docs' rendered blocks."""
