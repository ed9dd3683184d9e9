"""Command-line tools (pom_query, timing_report, evaluate_map)."""
