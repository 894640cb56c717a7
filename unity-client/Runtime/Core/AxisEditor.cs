// Placing the axis with the interacting hand's pinch, before the take: a pinch released
// away from the placed points places the next free one (q1, then q2) where it was
// released; a pinch that starts on a point (within GrabM) drags it and releasing moves it
// there; holding a point still for HoldToDeleteNs removes it. Sans-IO: positions and times
// in, VirtualPoint events out.
namespace Vrgps.Core
{
    public sealed class AxisEditor
    {
        public float GrabM = 0.03f, StillM = 0.01f;
        public long HoldToDeleteNs = 1000000000L;

        readonly Vec3?[] points = new Vec3?[2];
        bool wasClosed;
        int grabbed = -1;
        Vec3 grabStart;
        long grabStartNs;
        bool moved;
        bool spent;

        /// <summary>Where point q1 (0) or q2 (1) is, if placed.</summary>
        public Vec3? PointAt(int index) { return points[index]; }

        /// <summary>The point being dragged (0 or 1), or −1.</summary>
        public int Grabbed { get { return grabbed; } }

        static float Distance(Vec3 a, Vec3 b)
        {
            float dx = a.X - b.X, dy = a.Y - b.Y, dz = a.Z - b.Z;
            return (float)System.Math.Sqrt(dx * dx + dy * dy + dz * dz);
        }

        /// <summary>One frame of the interacting hand: whether it pinches and where (the
        /// thumb–index midpoint). Returns the edit this frame made, or null.</summary>
        public VirtualPoint Update(bool closed, Vec3 at, long nowNs)
        {
            VirtualPoint edit = null;
            if (closed && !wasClosed)
            {
                grabbed = -1;
                for (int i = 0; i < 2; i++)
                    if (points[i].HasValue && Distance(points[i].Value, at) < GrabM) { grabbed = i; break; }
                grabStart = at;
                grabStartNs = nowNs;
                moved = false;
                spent = false;
            }
            else if (closed && grabbed >= 0)
            {
                if (Distance(at, grabStart) > StillM) moved = true;
                if (!moved && nowNs - grabStartNs >= HoldToDeleteNs)
                {
                    edit = Make(grabbed, PointAction.Removed, points[grabbed].Value, nowNs);
                    points[grabbed] = null;
                    grabbed = -1;
                    spent = true;
                }
            }
            else if (!closed && wasClosed)
            {
                if (grabbed >= 0)
                {
                    if (moved)
                    {
                        points[grabbed] = at;
                        edit = Make(grabbed, PointAction.Moved, at, nowNs);
                    }
                    grabbed = -1;
                }
                else if (!spent && Distance(at, grabStart) < GrabM)
                {
                    int free = !points[0].HasValue ? 0 : !points[1].HasValue ? 1 : -1;
                    if (free >= 0)
                    {
                        points[free] = at;
                        edit = Make(free, PointAction.Placed, at, nowNs);
                    }
                }
            }
            wasClosed = closed;
            return edit;
        }

        static VirtualPoint Make(int index, PointAction action, Vec3 at, long nowNs)
        {
            return new VirtualPoint { HeadsetNs = nowNs, Point = index == 0 ? AxisPoint.Q1 : AxisPoint.Q2, Action = action, Position = at };
        }
    }
}
