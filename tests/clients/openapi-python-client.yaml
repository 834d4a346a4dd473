# openapi-python-client reads JSON and octet-stream bodies only: the figure, the log and
# the exports are bytes (`File`) under their own media types (it would read a text/*
# body as str into a BytesIO, and fail).
content_type_overrides:
  image/png: application/octet-stream
  image/svg+xml: application/octet-stream
  application/x-mcap: application/octet-stream
  application/xml: application/octet-stream
  text/csv: application/octet-stream
