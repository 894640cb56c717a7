// The bounded send queue: messages leave in the order they were queued; when it is full,
// the oldest pose or hands packet goes first (then the oldest other stream message), and
// control messages (Hello, VirtualPoint, SessionControl, completed ClockPong) are never
// dropped: past their own limit Enqueue says no, and the caller keeps them.
using System.Collections.Generic;

namespace Vrgps.Core
{
    public sealed class SendQueue
    {
        readonly object gate = new object();
        readonly LinkedList<Message> items = new LinkedList<Message>();
        readonly int streamCapacity;
        readonly int controlCapacity;
        int streamCount, controlCount;

        /// <summary>Stream messages dropped so far.</summary>
        public long Dropped { get; private set; }

        public SendQueue(int streamCapacity, int controlCapacity)
        {
            this.streamCapacity = streamCapacity;
            this.controlCapacity = controlCapacity;
        }

        /// <summary>Whether a message may never be dropped.</summary>
        public static bool IsControl(Message m)
        {
            switch (m.Type)
            {
                case MessageType.Hello:
                case MessageType.VirtualPoint:
                case MessageType.SessionControl:
                case MessageType.ClockPong:
                    return true;
                default:
                    return false;
            }
        }

        static bool IsPoseOrHands(Message m)
        {
            return m.Type == MessageType.HeadsetPose || m.Type == MessageType.Hands;
        }

        public int Count { get { lock (gate) return items.Count; } }

        /// <summary>Queues a message; false only for a control message past the control
        /// limit (nothing is dropped then).</summary>
        public bool Enqueue(Message m)
        {
            lock (gate)
            {
                if (IsControl(m))
                {
                    if (controlCount >= controlCapacity) return false;
                    controlCount++;
                    items.AddLast(m);
                    return true;
                }
                if (streamCount >= streamCapacity) DropOldestStream();
                streamCount++;
                items.AddLast(m);
                return true;
            }
        }

        void DropOldestStream()
        {
            LinkedListNode<Message> victim = null;
            for (var n = items.First; n != null; n = n.Next)
            {
                if (IsPoseOrHands(n.Value)) { victim = n; break; }
                if (victim == null && !IsControl(n.Value)) victim = n;
            }
            if (victim == null) return;
            items.Remove(victim);
            streamCount--;
            Dropped++;
        }

        /// <summary>The next message, or null when empty.</summary>
        public Message TryDequeue()
        {
            lock (gate)
            {
                var first = items.First;
                if (first == null) return null;
                items.RemoveFirst();
                if (IsControl(first.Value)) controlCount--; else streamCount--;
                return first.Value;
            }
        }

        /// <summary>Puts a message back at the front (a send that failed).</summary>
        public void PushFront(Message m)
        {
            lock (gate)
            {
                items.AddFirst(m);
                if (IsControl(m)) controlCount++; else streamCount++;
            }
        }

        /// <summary>Removes the messages a reconnection replaces (old pings and Hellos).</summary>
        public void RemoveWhere(System.Predicate<Message> match)
        {
            lock (gate)
            {
                var n = items.First;
                while (n != null)
                {
                    var next = n.Next;
                    if (match(n.Value))
                    {
                        if (IsControl(n.Value)) controlCount--; else streamCount--;
                        items.Remove(n);
                    }
                    n = next;
                }
            }
        }
    }
}
