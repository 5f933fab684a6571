# The game nodes: each hosts live sessions in its own memory and shares everything else through
# PostgreSQL.
#
# Why a StatefulSet and not a Deployment: a client's game socket must come back to the pod that
# holds its session, so each pod advertises http://territory.example/n/<pod name>/ and the proxy
# must turn <pod name> into that pod's address. Kubernetes DNS publishes
# <pod>.<headless service>.<namespace>.svc only for pods whose spec sets hostname and subdomain;
# a StatefulSet sets both for each pod (territory-node-0, -1, -2), a Deployment cannot (its pods
# share one template, and their random names are not known when it is written). Nothing here is
# stateful otherwise: /data is an emptyDir, pods start and stop in parallel, and any pod can be
# replaced; its live sessions end with it, as they would on a Deployment.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: territory-node
  namespace: territory
  labels: &labels
    app.kubernetes.io/name: territory
    app.kubernetes.io/component: node
    app.kubernetes.io/part-of: territory
spec:
  replicas: 3
  serviceName: territory-node-headless
  podManagementPolicy: Parallel
  selector:
    matchLabels:
      app.kubernetes.io/name: territory
      app.kubernetes.io/component: node
  template:
    metadata:
      labels: *labels
    spec:
      automountServiceAccountToken: false
      # Long enough for the node to close its sockets (code 1001) and record running jobs as
      # interrupted after SIGTERM.
      # Above the drain (TERRITORY_DRAIN_SECS, 20 s) and the 8 s the node takes to stop after it:
      # a pod stopped by a rolling update hands its games over instead of being killed mid-drain.
      terminationGracePeriodSeconds: 35
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: territory
          # Built from the repository's Dockerfile; push it to your registry and name it here.
          image: territory:latest
          imagePullPolicy: IfNotPresent
          args: ["serve"]
          env:
            # Defined before TERRITORY_PUBLIC_URL, which refers to it.
            - name: TERRITORY_NODE
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
            - name: TERRITORY_PUBLIC_URL
              value: http://territory.example/n/$(TERRITORY_NODE)
            - name: TERRITORY_DATABASE
              valueFrom:
                secretKeyRef:
                  name: territory-db
                  key: url
            - name: TERRITORY_BIND
              value: 0.0.0.0:8080
            - name: TERRITORY_DATA
              value: /data
            # The proxy pods' connections name the client in a PROXY protocol v2 header, which a
            # node reads only from these networks: set it to your cluster's pod CIDR (here
            # kubeadm's and flannel's default), or narrower if your proxy pods' addresses are.
            - name: TERRITORY_TRUSTED_PROXIES
              value: 10.244.0.0/16
            - name: RUST_LOG
              value: info
          ports:
            - name: http
              containerPort: 8080
          # The first start may train the default guards for a few seconds before /health is up.
          # The probes run `territory healthcheck` in the pod, which asks over loopback: the
          # kubelet's own HTTP probes come from an address that some networks (a bridge's gateway)
          # take from the pod CIDR, which TERRITORY_TRUSTED_PROXIES trusts, and a trusted peer
          # without a PROXY header is refused.
          startupProbe:
            exec:
              command: ["territory", "healthcheck", "--timeout", "2"]
            periodSeconds: 2
            timeoutSeconds: 3
            failureThreshold: 30
          readinessProbe:
            exec:
              command: ["territory", "healthcheck", "--timeout", "2"]
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 2
          # Readiness fails while the node drains (/health is 503 `draining`), so the Service stops
          # sending it players; liveness takes a draining node as alive (`--alive`).
          livenessProbe:
            exec:
              command: ["territory", "healthcheck", "--alive", "--timeout", "4"]
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 3
          resources:
            requests:
              cpu: 500m
              memory: 256Mi
            limits:
              cpu: "2"
              memory: 1Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /data
            - name: tmp
              mountPath: /tmp
      volumes:
        # Scratch only: what must outlive the pod is in PostgreSQL.
        - name: data
          emptyDir:
            sizeLimit: 1Gi
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
---
# The nodes as one address, for anything in the cluster that does not care which node answers.
apiVersion: v1
kind: Service
metadata:
  name: territory-node
  namespace: territory
  labels:
    app.kubernetes.io/name: territory
    app.kubernetes.io/component: node
spec:
  selector:
    app.kubernetes.io/name: territory
    app.kubernetes.io/component: node
  ports:
    - name: http
      port: 8080
      targetPort: http
---
# One DNS record per ready pod: territory-node-headless.territory.svc.cluster.local lists them
# all (the proxy's round-robin), territory-node-N.territory-node-headless... names one (the
# proxy's /n/<pod>/ routes). It is also the StatefulSet's serviceName.
apiVersion: v1
kind: Service
metadata:
  name: territory-node-headless
  namespace: territory
  labels:
    app.kubernetes.io/name: territory
    app.kubernetes.io/component: node
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: territory
    app.kubernetes.io/component: node
  ports:
    - name: http
      port: 8080
      targetPort: http
