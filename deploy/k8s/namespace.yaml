# Everything Territory runs lives in one namespace; the proxy config names it in DNS names.
apiVersion: v1
kind: Namespace
metadata:
  name: territory
  labels:
    app.kubernetes.io/part-of: territory
    # The pods below ask for nothing more than the restricted profile allows.
    pod-security.kubernetes.io/enforce: restricted
