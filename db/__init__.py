"""The project file: one SQLite ``*.survey`` file per survey (schema, migrations, repository API)."""
