"""LTM storage backends (SQLite first; one file per backend behind one interface)."""

from robolethe.store.sqlite import EntityInfo, LedgerRow, PendingWrite, SQLiteStore, open_ltm, remove_ltm

__all__ = ["EntityInfo", "LedgerRow", "PendingWrite", "SQLiteStore", "open_ltm", "remove_ltm"]
