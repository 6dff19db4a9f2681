"""The study (issue 17): suites of heads, recipes and families, run in phases and reported."""
