"""The paper's experiments, tables, figures and report (``quadrl reproduce``)."""
