# The front door: territory.example points at the proxy Service. The proxy keeps no state (a
# session's node is named in its URL), so it can run several replicas.
apiVersion: v1
kind: ConfigMap
metadata:
  name: territory-proxy
  namespace: territory
  labels:
    app.kubernetes.io/name: territory
    app.kubernetes.io/component: proxy
data:
  haproxy.cfg: |
    # HAProxy for Territory on Kubernetes; deploy/haproxy.cfg is the same design for compose.
    #
    # Routing:
    #   /n/<pod>/<rest>  ->  that pod, as /<rest>. Each node advertises
    #                        http://territory.example/n/<its pod name>, and a live session's
    #                        WebSocket must reach the pod that holds it. Pod names are known only
    #                        at run time, so no server line can name them: instead, for each such
    #                        request, the proxy resolves <pod>.territory-node-headless.territory
    #                        .svc.cluster.local (the per-pod record the StatefulSet gets) with
    #                        do-resolve and sends the request to that address. The path must match
    #                        territory-node-<N>, so a client cannot steer the proxy at any other
    #                        name.
    #   anything else    ->  round-robin over every ready pod: server-template fills up to 16
    #                        servers from the headless Service's A records, and keeps them current.
    #
    # A pod that is not ready has no DNS record: its pinned requests get 503, which is right, since
    # no other pod has its sessions.
    #
    # Who the client is: both server lines have send-proxy-v2, so each connection to a pod starts
    # with a PROXY protocol v2 header naming the client; the pods trust it from
    # TERRITORY_TRUSTED_PROXIES (node.yaml: the pod network) and refuse it from anyone else. The
    # health checks carry the header too, with the LOCAL command (the proxy itself).

    global
        log stdout format raw local0 info
        maxconn 4096
        # On reload or stop, give open game sockets a moment, then close them rather than linger.
        hard-stop-after 30s

    # The cluster DNS, as the kubelet wrote it into the proxy pod's /etc/resolv.conf. Names below
    # are fully qualified because HAProxy's resolver does not apply the search list.
    resolvers k8s
        parse-resolv-conf
        resolve_retries 3
        timeout resolve 1s
        timeout retry 1s
        hold valid 5s
        hold nx 2s
        hold other 2s
        hold obsolete 5s
        accepted_payload_size 8192

    defaults
        mode http
        log global
        option httplog
        option dontlognull
        option forwardfor
        # HAProxy keeps connections alive on both sides and turns a connection into a tunnel once
        # the node answers 101 Switching Protocols, so WebSocket upgrades need no option.
        timeout connect 5s
        # A node that refuses a connection (stopped, killed) is marked down at once and the
        # request goes to another node, instead of waiting out three failed health checks.
        retries 3
        option redispatch 1
        timeout http-request 10s
        timeout http-keep-alive 10s
        timeout queue 10s
        # Long enough for the job progress stream (server-sent events: plain HTTP, no tunnel).
        timeout client 5m
        timeout server 5m
        # An upgraded game socket may stay quiet (a spectator, a paused game) for a long time.
        timeout tunnel 1h
        timeout client-fin 10s
        timeout server-fin 10s

    frontend front
        bind :8080
        # The proxy's own liveness, for its probes, answered without asking any pod.
        monitor-uri /_proxy/health

        # /n/<pod> without the slash would make the client's relative URLs resolve against /n/.
        http-request redirect code 308 location %[path]/ if { path_reg ^/n/[^/]+$ }

        acl pinned path_reg ^/n/territory-node-[0-9]+/
        http-request return status 404 content-type text/plain string "unknown node\n" if { path_beg /n/ } !pinned

        http-request set-var(txn.pod) path,field(3,/) if pinned
        http-request set-var-fmt(txn.fqdn) %[var(txn.pod)].territory-node-headless.territory.svc.cluster.local if pinned
        http-request do-resolve(txn.podip,k8s,ipv4) var(txn.fqdn) if pinned
        http-request return status 503 content-type text/plain string "node not available\n" if pinned !{ var(txn.podip) -m found }

        use_backend pinned if pinned
        default_backend nodes

    backend nodes
        balance roundrobin
        option httpchk GET /health
        http-check expect status 200
        server-template pod 16 territory-node-headless.territory.svc.cluster.local:8080 resolvers k8s resolve-prefer ipv4 init-addr none check inter 2s fall 3 rise 2 observe layer4 error-limit 1 on-error mark-down send-proxy-v2

    # The destination is the address do-resolve found; the 0.0.0.0 server takes it from set-dst.
    # replace-path rewrites only the path; the query string (the WebSocket token) is kept.
    backend pinned
        http-request set-header X-Forwarded-Prefix /n/%[var(txn.pod)]
        http-request replace-path ^/n/[^/]+(/.*)$ \1
        http-request set-dst var(txn.podip)
        server pod 0.0.0.0:8080 send-proxy-v2
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: territory-proxy
  namespace: territory
  labels: &labels
    app.kubernetes.io/name: territory
    app.kubernetes.io/component: proxy
    app.kubernetes.io/part-of: territory
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: territory
      app.kubernetes.io/component: proxy
  template:
    metadata:
      labels: *labels
    spec:
      automountServiceAccountToken: false
      securityContext:
        # The haproxy image's own unprivileged user; port 8080 needs no capability.
        runAsNonRoot: true
        runAsUser: 99
        runAsGroup: 99
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: haproxy
          image: haproxy:2.6
          imagePullPolicy: IfNotPresent
          ports:
            - name: http
              containerPort: 8080
          readinessProbe:
            httpGet:
              path: /_proxy/health
              port: http
            periodSeconds: 5
          livenessProbe:
            httpGet:
              path: /_proxy/health
              port: http
            periodSeconds: 10
            failureThreshold: 3
          resources:
            requests:
              cpu: 100m
              memory: 64Mi
            limits:
              cpu: "1"
              memory: 256Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            # A directory mount, not subPath, so an edited ConfigMap reaches the pod (HAProxy
            # still reads it only at start: roll the Deployment after a change).
            - name: config
              mountPath: /usr/local/etc/haproxy
              readOnly: true
      volumes:
        - name: config
          configMap:
            name: territory-proxy
---
# territory.example should point at this Service's external address. On a cluster without a
# load balancer, change the type to ClusterIP and put an Ingress in front instead.
apiVersion: v1
kind: Service
metadata:
  name: territory-proxy
  namespace: territory
  labels:
    app.kubernetes.io/name: territory
    app.kubernetes.io/component: proxy
spec:
  type: LoadBalancer
  selector:
    app.kubernetes.io/name: territory
    app.kubernetes.io/component: proxy
  ports:
    - name: http
      port: 80
      targetPort: http
