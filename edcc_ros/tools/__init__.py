"""Command-line tools: paper reproduction, experiment runner, bag analysis, benchmarks."""
