"""drawlab's database defaults and what a SQLite file looks like, without SQLAlchemy (so
`drawlab query` on a SQLite file starts quickly); ``pipeline.db`` builds on them."""

DEFAULT_DB_URL = "sqlite:///drawlab.db"
DB_URL_ENV = "DRAWLAB_DB"
SQLITE_BUSY_TIMEOUT_S = 30.0
SQLITE_SUFFIXES = (".db", ".sqlite", ".sqlite3", ".db3")  # a plain --db path with one is a SQLite file
SQLITE_HEADER = b"SQLite format 3\x00"  # the first 16 bytes of every SQLite database file
