"""Shared test set-up: no Rerun analytics, headless matplotlib."""
import os

os.environ.setdefault("RERUN_ANALYTICS", "0")  # rerun-sdk honours this; CI also runs `rerun analytics disable`
os.environ.setdefault("MPLBACKEND", "Agg")
