# openapi-python-client reads JSON and octet-stream bodies only: the figure and the log
# are bytes (`File`) under their own media types.
content_type_overrides:
  image/png: application/octet-stream
  image/svg+xml: application/octet-stream
  application/x-mcap: application/octet-stream
