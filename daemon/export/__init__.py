"""`crackwatch export`: the history (CSV, JSON), the breaks' geometry (GeoJSON, DXF), a report.

geometry.py reads each break's latest centreline and states its frame; geojson.py
and dxf.py write it; htmlreport.py renders a period's plots, tables and alerts as
one self-contained HTML page that prints well. The history formats are those of
`crackwatch history` (report.history_csv, HistoryRow.to_json).
"""
