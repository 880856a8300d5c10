"""SPOC's evolution: the EA (Algorithm 2), its SQLite archive, campaigns, exploration, statistics, reports."""
