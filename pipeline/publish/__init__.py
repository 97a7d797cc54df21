"""What users read: the report and its figures, exports, SQL queries, terminal tables, and the commands that write forecasts, designs and grids."""
