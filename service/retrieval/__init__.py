"""Nearest neighbours and retrieval quality: exact and approximate indexes (neighbors,
approximate), PSB metrics (metrics), stored-collection benchmarks (benchmark), report.json/md
(report) and figures (plots).
"""
