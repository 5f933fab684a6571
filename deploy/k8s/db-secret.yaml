# Where the nodes and workers find PostgreSQL. The value here is a placeholder: replace it (or
# create the Secret from your secret store) before applying. The key is `url`, one libpq URL.
apiVersion: v1
kind: Secret
metadata:
  name: territory-db
  namespace: territory
  labels:
    app.kubernetes.io/part-of: territory
type: Opaque
stringData:
  url: postgres://territory:CHANGE-ME@postgres.example:5432/territory?sslmode=require
