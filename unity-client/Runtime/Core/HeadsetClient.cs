// The headset's connection to the server's WebSocket (/v1/rigs/<rig>/headset, with the
// rig's token): reconnects with backoff, sends Hello and the session's context first on
// every connection, syncs the clock, retries controls until answered, and sends the rest
// from a bounded queue. Thread-safe: the app calls it from its main thread; the network
// runs on a task of its own.
using System;
using System.IO;
using System.Net.WebSockets;
using System.Threading;
using System.Threading.Tasks;

namespace Vrgps.Core
{
    /// <summary>The headset's monotonic clock, nanoseconds (any epoch).</summary>
    public interface IHeadsetClock
    {
        long NowNs();
    }

    /// <summary>A Stopwatch-based monotonic clock.</summary>
    public sealed class MonotonicClock : IHeadsetClock
    {
        readonly System.Diagnostics.Stopwatch watch = System.Diagnostics.Stopwatch.StartNew();

        public long NowNs()
        {
            return (long)(watch.ElapsedTicks * (1e9 / System.Diagnostics.Stopwatch.Frequency));
        }
    }

    public enum ConnectionState { Connecting, Connected, Disconnected, Stopped }

    public sealed class HeadsetClient : IDisposable
    {
        readonly Uri url;
        readonly string token;
        readonly Hello hello;
        readonly IHeadsetClock clock;
        readonly object gate = new object();
        CancellationTokenSource stop = new CancellationTokenSource();
        Task loop;
        uint poseSeq, handsSeq;
        volatile bool recording;

        /// <summary>The session: controls until answered, and the context.</summary>
        public readonly Session Session = new Session();
        /// <summary>The clock exchange (its state changes on the network task: read its
        /// numbers, do not call it).</summary>
        public readonly ClockSync Clock = new ClockSync();
        /// <summary>Everything but controls, bounded.</summary>
        public readonly SendQueue Queue;

        /// <summary>Backoff after a failed connection: first delay and ceiling, ms.</summary>
        public int BackoffFirstMs = 250, BackoffMaxMs = 5000;

        public ConnectionState State { get; private set; }
        /// <summary>Connections made so far.</summary>
        public int Connections { get; private set; }
        /// <summary>The server's last RecordingState, or null.</summary>
        public RecordingState LastRecordingState { get; private set; }
        /// <summary>The last Reject, or null.</summary>
        public Reject LastReject { get; private set; }

        public event Action<ConnectionState> ConnectionChanged;
        public event Action<RecordingState> RecordingStateChanged;
        public event Action<uint> Acked;
        public event Action<Reject> Rejected;
        /// <summary>Diagnostics, one line each.</summary>
        public event Action<string> Log;

        /// <summary>A client for <paramref name="url"/> (ws://host:port/v1/rigs/RIG/headset).</summary>
        public HeadsetClient(Uri url, string token, Hello hello, IHeadsetClock clock, int streamCapacity = 512)
        {
            this.url = url;
            this.token = token;
            this.hello = hello;
            this.clock = clock;
            Queue = new SendQueue(streamCapacity, 4096);
            State = ConnectionState.Disconnected;
            // Small frames (pings, controls) must not wait behind Nagle's algorithm: their
            // latency is the clock fit's uncertainty. Mono's ClientWebSocket connects through
            // the ServicePoint machinery, which reads this.
            System.Net.ServicePointManager.UseNagleAlgorithm = false;
        }

        /// <summary>The server's certificate's SHA-256 fingerprint ("AB:CD:…", as its log and
        /// /healthz show it) for a wss:// URL: only that certificate is accepted. Null or
        /// empty: the URL's own rules (ws://, or wss:// with the platform's trust).</summary>
        public string PinnedCertificateSha256;

        /// <summary>Why the last pinned connection was refused, if one was.</summary>
        public string LastPinRefusal { get; private set; }

        /// <summary>What the headset believes: a take is recording. Repeated in every pose.</summary>
        public bool Recording { get { return recording; } set { recording = value; } }

        public long NowNs() { return clock.NowNs(); }

        public void Start()
        {
            lock (gate)
            {
                if (loop != null) return;
                loop = Task.Run(() => Run(stop.Token));
            }
        }

        /// <summary>How long <see cref="Stop"/> gives the connection to send what is
        /// queued and close with a close frame before it is cut.</summary>
        public int CloseTimeoutMs = 2000;

        volatile bool closing;

        /// <summary>Stops: sends what is queued, closes the WebSocket with a close frame
        /// (1000, "headset stopped"), and ends the network task; after
        /// <see cref="CloseTimeoutMs"/> it is cut instead.</summary>
        public void Stop()
        {
            closing = true;
            // Not connected (waiting out a backoff, or connecting): nothing to close.
            if (State != ConnectionState.Connected) stop.Cancel();
            var l = loop;
            bool ended = false;
            if (l != null)
            {
                try { ended = l.Wait(CloseTimeoutMs); } catch (AggregateException) { ended = true; }
            }
            stop.Cancel();
            if (l != null && !ended)
            {
                try { l.Wait(1000); } catch (AggregateException) { }
            }
            SetState(ConnectionState.Stopped);
        }

        public void Dispose() { Stop(); }

        // ---- What the app sends ----

        public void SendPose(Vec3 position, Quat rotation, TrackingState tracking, long headsetNs)
        {
            Queue.Enqueue(new HeadsetPose
            {
                HeadsetNs = headsetNs,
                Seq = ++poseSeq,
                Position = position,
                Rotation = rotation,
                Tracking = tracking,
                Recording = recording,
            });
        }

        public void SendHands(Hand left, Hand right, long headsetNs)
        {
            Queue.Enqueue(new Hands { HeadsetNs = headsetNs, Seq = ++handsSeq, Left = left, Right = right });
        }

        public void SendStatus(float battery, bool charging, bool trackingLost, uint recentres)
        {
            Queue.Enqueue(new Status { HeadsetNs = NowNs(), BatteryLevel = battery, Charging = charging, TrackingLost = trackingLost, RecentreCount = recentres });
        }

        public void PlacePoint(AxisPoint point, PointAction action, Vec3 position)
        {
            VirtualPoint v;
            lock (gate) v = Session.Point(point, action, position, NowNs());
            if (!Queue.Enqueue(v))
                Say("send queue full of control messages: the point is kept in the session and replayed on reconnect");
        }

        public uint SelectObject(string objectId, PartClass partClass)
        {
            lock (gate) return Session.SelectObject(objectId, partClass, NowNs()).RequestId;
        }

        public uint SetView(ushort view) { lock (gate) return Session.SetView(view, NowNs()).RequestId; }

        public uint StartRecording() { lock (gate) return Session.Control(Command.StartRecording, NowNs()).RequestId; }

        public uint StopRecording() { lock (gate) return Session.Control(Command.StopRecording, NowNs()).RequestId; }

        public uint DiscardLastTake() { lock (gate) return Session.Control(Command.DiscardLastTake, NowNs()).RequestId; }

        // ---- The network task ----

        void SetState(ConnectionState s)
        {
            if (State == s) return;
            State = s;
            var h = ConnectionChanged;
            if (h != null) h(s);
        }

        void Say(string line)
        {
            var h = Log;
            if (h != null) h(line);
        }

        async Task Run(CancellationToken cancel)
        {
            int backoff = BackoffFirstMs;
            var rng = new Random();
            while (!cancel.IsCancellationRequested && !closing)
            {
                SetState(ConnectionState.Connecting);
                var started = DateTime.UtcNow;
                WebSocket ws = null;
                try
                {
                    ws = await Open(cancel).ConfigureAwait(false);
                    Connections++;
                    SetState(ConnectionState.Connected);
                    Say("connected to " + url);
                    await Connected(ws, cancel).ConfigureAwait(false);
                }
                catch (OperationCanceledException)
                {
                    break;
                }
                catch (PinMismatchException e)
                {
                    LastPinRefusal = e.Message;
                    Say("refused: " + e.Message);
                }
                catch (Exception e)
                {
                    var pin = Inner<PinMismatchException>(e);
                    if (pin != null)
                    {
                        LastPinRefusal = pin.Message;
                        Say("refused: " + pin.Message);
                    }
                    else Say("connection: " + e.GetType().Name + ": " + e.Message);
                }
                finally
                {
                    if (ws != null) ws.Dispose();
                }
                if (cancel.IsCancellationRequested || closing) break;
                SetState(ConnectionState.Disconnected);
                // A connection that lasted resets the backoff.
                if ((DateTime.UtcNow - started).TotalMilliseconds > 5000) backoff = BackoffFirstMs;
                int wait = backoff + rng.Next(backoff / 4 + 1);
                backoff = Math.Min(backoff * 2, BackoffMaxMs);
                try { await Task.Delay(wait, cancel).ConfigureAwait(false); }
                catch (OperationCanceledException) { break; }
            }
        }

        /// <summary>A ws:// or wss:// connection; with <see cref="PinnedCertificateSha256"/>,
        /// a wss:// one that accepts only that certificate.</summary>
        async Task<WebSocket> Open(CancellationToken cancel)
        {
            if (!string.IsNullOrEmpty(PinnedCertificateSha256))
                return await PinnedSocket.ConnectAsync(url, token, PinnedCertificateSha256, cancel).ConfigureAwait(false);
            var ws = new ClientWebSocket();
            try
            {
                ws.Options.SetRequestHeader("Authorization", "Bearer " + token);
                await ws.ConnectAsync(url, cancel).ConfigureAwait(false);
                return ws;
            }
            catch
            {
                ws.Dispose();
                throw;
            }
        }

        static T Inner<T>(Exception e) where T : Exception
        {
            for (var x = e; x != null; x = x.InnerException)
                if (x is T t) return t;
            return null;
        }

        async Task Connected(WebSocket ws, CancellationToken cancel)
        {
            lock (gate) Clock.Reset();
            // Old pings, pongs and points are replaced by this connection's.
            Queue.RemoveWhere(m => m.Type == MessageType.ClockPing || m.Type == MessageType.ClockPong
                || m.Type == MessageType.VirtualPoint || m.Type == MessageType.Hello);
            await Send(ws, hello, cancel).ConfigureAwait(false);
            System.Collections.Generic.List<Message> replay;
            lock (gate) replay = Session.Replay(NowNs());
            foreach (var m in replay) await Send(ws, m, cancel).ConfigureAwait(false);
            using (var linked = CancellationTokenSource.CreateLinkedTokenSource(cancel))
            {
                var receiving = Receive(ws, linked.Token);
                try
                {
                    while (!cancel.IsCancellationRequested && !closing && ws.State == WebSocketState.Open && !receiving.IsCompleted)
                    {
                        long now = NowNs();
                        ClockPing ping;
                        // The receiving task completes pongs: the clock's state is shared.
                        lock (gate) ping = Clock.MaybePing(now);
                        if (ping != null) await Send(ws, ping, cancel).ConfigureAwait(false);
                        System.Collections.Generic.List<SessionControl> due;
                        lock (gate) due = Session.Due(now);
                        foreach (var c in due) await Send(ws, c, cancel).ConfigureAwait(false);
                        bool sent = false;
                        for (int i = 0; i < 64; i++)
                        {
                            var m = Queue.TryDequeue();
                            if (m == null) break;
                            try
                            {
                                await Send(ws, m, cancel).ConfigureAwait(false);
                            }
                            catch
                            {
                                // Not sent: it goes out on the next connection (controls
                                // are never lost; a pose may be dropped there for newer ones).
                                Queue.PushFront(m);
                                throw;
                            }
                            sent = true;
                        }
                        if (!sent) await Task.Delay(5, cancel).ConfigureAwait(false);
                    }
                    if (receiving.IsCompleted) await receiving.ConfigureAwait(false);
                    if (closing && ws.State == WebSocketState.Open)
                    {
                        // What is queued goes out first, then the close frame.
                        for (var m = Queue.TryDequeue(); m != null; m = Queue.TryDequeue())
                            await Send(ws, m, cancel).ConfigureAwait(false);
                        await ws.CloseOutputAsync(WebSocketCloseStatus.NormalClosure, "headset stopped", cancel).ConfigureAwait(false);
                        Say("closed the connection");
                    }
                }
                finally
                {
                    linked.Cancel();
                }
            }
        }

        async Task Send(WebSocket ws, Message m, CancellationToken cancel)
        {
            var frame = Codec.Encode(m);
            await ws.SendAsync(new ArraySegment<byte>(frame), WebSocketMessageType.Binary, true, cancel).ConfigureAwait(false);
        }

        async Task Receive(WebSocket ws, CancellationToken cancel)
        {
            var buffer = new byte[64 * 1024];
            var message = new MemoryStream();
            while (!cancel.IsCancellationRequested && ws.State == WebSocketState.Open)
            {
                var r = await ws.ReceiveAsync(new ArraySegment<byte>(buffer), cancel).ConfigureAwait(false);
                if (r.MessageType == WebSocketMessageType.Close)
                {
                    Say("server closed the connection: " + r.CloseStatusDescription);
                    return;
                }
                message.Write(buffer, 0, r.Count);
                if (!r.EndOfMessage) continue;
                var frame = message.ToArray();
                message.SetLength(0);
                if (r.MessageType != WebSocketMessageType.Binary) continue;
                Message m;
                try
                {
                    m = Codec.Decode(frame);
                }
                catch (DecodeException e)
                {
                    Say("undecodable frame from the server (" + e.Code + "): " + e.Message);
                    continue;
                }
                Handle(m);
            }
        }

        void Handle(Message m)
        {
            switch (m.Type)
            {
                case MessageType.ClockPong:
                {
                    ClockPong done;
                    lock (gate) done = Clock.Complete((ClockPong)m, NowNs());
                    if (done != null) Queue.Enqueue(done);
                    break;
                }
                case MessageType.Ack:
                {
                    var id = ((Ack)m).RequestId;
                    bool was;
                    lock (gate) was = Session.Answered(id);
                    var h = Acked;
                    if (was && h != null) h(id);
                    break;
                }
                case MessageType.Reject:
                {
                    var r = (Reject)m;
                    LastReject = r;
                    if (r.RequestId != 0) lock (gate) Session.Answered(r.RequestId);
                    Say("rejected (" + r.Code + "): " + r.Reason);
                    var h = Rejected;
                    if (h != null) h(r);
                    break;
                }
                case MessageType.RecordingState:
                {
                    var s = (RecordingState)m;
                    var before = LastRecordingState;
                    LastRecordingState = s;
                    recording = s.State == RecState.Recording;
                    var h = RecordingStateChanged;
                    if (h != null && (before == null || before.State != s.State || before.TakeCount != s.TakeCount))
                        h(s);
                    break;
                }
            }
        }
    }
}
