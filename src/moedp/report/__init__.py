"""`moedp report`: the paper's tables and figures rebuilt from run folders (runs, tables, figures)."""
