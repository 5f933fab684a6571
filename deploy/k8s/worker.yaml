# Training workers: they take trials from PostgreSQL and serve only /health and /metrics, so no
# client needs to reach a given one and a Deployment fits. Scale replicas to the CPU you have.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: territory-worker
  namespace: territory
  labels: &labels
    app.kubernetes.io/name: territory
    app.kubernetes.io/component: worker
    app.kubernetes.io/part-of: territory
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: territory
      app.kubernetes.io/component: worker
  template:
    metadata:
      labels: *labels
    spec:
      automountServiceAccountToken: false
      # A trial that is stopped is recorded as interrupted; give the worker time to say so.
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: territory
          image: territory:latest
          imagePullPolicy: IfNotPresent
          # Training threads follow the CPU limit below.
          args: ["worker", "--threads", "2"]
          env:
            - name: TERRITORY_NODE
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
            - name: TERRITORY_DATABASE
              valueFrom:
                secretKeyRef:
                  name: territory-db
                  key: url
            - name: TERRITORY_BIND
              value: 0.0.0.0:8080
            - name: RUST_LOG
              value: info
          ports:
            - name: http
              containerPort: 8080
          readinessProbe:
            httpGet:
              path: /health
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
          livenessProbe:
            httpGet:
              path: /health
              port: http
            initialDelaySeconds: 5
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 3
          resources:
            requests:
              cpu: "1"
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
        - name: data
          emptyDir:
            sizeLimit: 1Gi
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
