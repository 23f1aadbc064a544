"""`moedp report`: the paper's tables and figures rebuilt from run folders (runs, tables, figures);
`moedp export`: finished run folders copied small for committing, the folders the report reads (export)."""
