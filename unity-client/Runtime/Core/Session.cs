// What the annotator has told the server, kept so that nothing is lost across
// reconnections: every SessionControl until it is acknowledged or rejected (retried with
// its request id), and the session's context (object, view, the two axis points), sent
// again on every new connection, since a restarted server knows none of it.
using System.Collections.Generic;

namespace Vrgps.Core
{
    public sealed class Session
    {
        /// <summary>Time before an unanswered control is sent again, ns.</summary>
        public long RetryNs = 1000000000L;

        uint nextRequestId = 1;
        readonly SortedDictionary<uint, Pending> pending = new SortedDictionary<uint, Pending>();

        sealed class Pending
        {
            public SessionControl Message;
            public long LastSentNs;
            public int Attempts;
        }

        /// <summary>The object selected, or null.</summary>
        public string ObjectId { get; private set; }
        public PartClass PartClass { get; private set; }
        /// <summary>The view selected, or -1.</summary>
        public int ViewIndex { get; private set; }
        readonly VirtualPoint[] points = new VirtualPoint[2];

        public Session() { ViewIndex = -1; }

        /// <summary>Controls not yet answered.</summary>
        public int PendingCount { get { return pending.Count; } }

        /// <summary>A new control with the next request id, remembered until answered.</summary>
        public SessionControl Control(Command command, long nowNs)
        {
            var c = new SessionControl { HeadsetNs = nowNs, RequestId = nextRequestId++, Command = command };
            pending[c.RequestId] = new Pending { Message = c, LastSentNs = long.MinValue };
            return c;
        }

        public SessionControl SelectObject(string objectId, PartClass partClass, long nowNs)
        {
            ObjectId = objectId;
            PartClass = partClass;
            var c = Control(Command.SelectObject, nowNs);
            c.ObjectId = objectId;
            c.PartClass = partClass;
            return c;
        }

        public SessionControl SetView(ushort view, long nowNs)
        {
            ViewIndex = view;
            var c = Control(Command.SetView, nowNs);
            c.ViewIndex = view;
            return c;
        }

        /// <summary>An axis point placed, moved or removed.</summary>
        public VirtualPoint Point(AxisPoint point, PointAction action, Vec3 position, long nowNs)
        {
            var v = new VirtualPoint { HeadsetNs = nowNs, Point = point, Action = action, Position = position };
            points[(int)point - 1] = action == PointAction.Removed ? null : v;
            return v;
        }

        /// <summary>Whether the point is placed.</summary>
        public bool Placed(AxisPoint point) { return points[(int)point - 1] != null; }

        /// <summary>A control was applied (Ack) or refused (Reject): it is no longer retried.
        /// False when it was not pending.</summary>
        public bool Answered(uint requestId) { return pending.Remove(requestId); }

        /// <summary>Controls to send now: never sent, or unanswered for RetryNs.</summary>
        public List<SessionControl> Due(long nowNs)
        {
            var due = new List<SessionControl>();
            foreach (var p in pending.Values)
            {
                if (p.LastSentNs == long.MinValue || nowNs - p.LastSentNs >= RetryNs)
                {
                    p.LastSentNs = nowNs;
                    p.Attempts++;
                    due.Add(p.Message);
                }
            }
            return due;
        }

        /// <summary>What a new connection must carry after its Hello: the context (object,
        /// view and points, unless a pending control already carries it), then every pending
        /// control, in request order.</summary>
        public List<Message> Replay(long nowNs)
        {
            var out_ = new List<Message>();
            bool objectPending = false, viewPending = false;
            foreach (var p in pending.Values)
            {
                if (p.Message.Command == Command.SelectObject) objectPending = true;
                if (p.Message.Command == Command.SetView) viewPending = true;
            }
            if (ObjectId != null && !objectPending) SelectObject(ObjectId, PartClass, nowNs);
            if (ViewIndex >= 0 && !viewPending) SetView((ushort)ViewIndex, nowNs);
            // Object and view first, then the points (the take can be armed), then the rest.
            var rest = new List<Message>();
            foreach (var p in pending.Values)
            {
                p.LastSentNs = nowNs;
                p.Attempts++;
                var c = p.Message;
                if (c.Command == Command.SelectObject || c.Command == Command.SetView) out_.Add(c); else rest.Add(c);
            }
            foreach (var v in points)
            {
                if (v != null)
                    out_.Add(new VirtualPoint { HeadsetNs = nowNs, Point = v.Point, Action = PointAction.Placed, Position = v.Position });
            }
            out_.AddRange(rest);
            return out_;
        }
    }
}
