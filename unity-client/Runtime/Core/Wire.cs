// Little-endian field writers and validating readers for the protocol's payloads.
using System;
using System.Collections.Generic;
using System.Text;

namespace Vrgps.Core
{
    /// <summary>Why a frame was refused: the protocol's rejection codes.</summary>
    public enum RejectCode : ushort
    {
        BadMagic = 1,
        UnsupportedVersion = 2,
        UnknownType = 3,
        Truncated = 4,
        Oversize = 5,
        BadChecksum = 6,
        NonFinite = 7,
        NotUnitQuaternion = 8,
        ImageSizeMismatch = 9,
        InvalidValue = 10,
        InvalidString = 11,
        TrailingBytes = 12,
        NotAllowed = 13,
        Unauthorized = 14,
        Unavailable = 15,
        WrongState = 16,
    }

    /// <summary>A frame that cannot be decoded, with the reason and, where it applies, the
    /// frame offset of the bad field.</summary>
    public sealed class DecodeException : Exception
    {
        public readonly RejectCode Code;
        public readonly int Offset;

        public DecodeException(RejectCode code, int offset, string detail)
            : base(detail)
        {
            Code = code;
            Offset = offset;
        }
    }

    /// <summary>Appends little-endian fields.</summary>
    public sealed class WireWriter
    {
        readonly List<byte> bytes = new List<byte>(64);

        public int Length { get { return bytes.Count; } }

        public byte[] ToArray() { return bytes.ToArray(); }

        public void U8(byte v) { bytes.Add(v); }

        public void Bool(bool v) { bytes.Add(v ? (byte)1 : (byte)0); }

        public void U16(ushort v) { bytes.Add((byte)v); bytes.Add((byte)(v >> 8)); }

        public void U32(uint v)
        {
            for (int i = 0; i < 4; i++) bytes.Add((byte)(v >> (8 * i)));
        }

        public void U64(ulong v)
        {
            for (int i = 0; i < 8; i++) bytes.Add((byte)(v >> (8 * i)));
        }

        public void I64(long v) { U64((ulong)v); }

        public void F32(float v) { U32(BitConverter.ToUInt32(BitConverter.GetBytes(v), 0)); }

        public void F64(double v) { U64((ulong)BitConverter.DoubleToInt64Bits(v)); }

        public void Vec3(Vec3 v) { F32(v.X); F32(v.Y); F32(v.Z); }

        public void Quat(Quat q) { F32(q.X); F32(q.Y); F32(q.Z); F32(q.W); }

        public void Str(string s)
        {
            var b = Encoding.UTF8.GetBytes(s ?? "");
            if (b.Length > Wire.MaxString)
                throw new ArgumentException("string longer than 1024 bytes");
            U16((ushort)b.Length);
            bytes.AddRange(b);
        }

        public void Blob(byte[] b)
        {
            U32((uint)b.Length);
            bytes.AddRange(b);
        }
    }

    /// <summary>Reads little-endian fields from a payload, checking each as it goes; errors
    /// carry frame offsets (payload offset + 16).</summary>
    public sealed class WireReader
    {
        readonly byte[] data;
        readonly int end;
        int pos;
        readonly int frameBase;

        public WireReader(byte[] data, int offset, int count, int frameBase)
        {
            this.data = data;
            pos = offset;
            end = offset + count;
            this.frameBase = frameBase - offset;
        }

        /// <summary>The frame offset of the next field.</summary>
        public int FrameOffset { get { return pos + frameBase; } }

        public bool AtEnd { get { return pos == end; } }

        void Need(int n, string field)
        {
            if (end - pos < n)
                throw new DecodeException(RejectCode.Truncated, FrameOffset, field + " ends early");
        }

        public byte U8(string field) { Need(1, field); return data[pos++]; }

        public bool Bool(string field)
        {
            int at = FrameOffset;
            byte b = U8(field);
            if (b > 1) throw new DecodeException(RejectCode.InvalidValue, at, field + " is not 0 or 1");
            return b == 1;
        }

        public ushort U16(string field)
        {
            Need(2, field);
            ushort v = (ushort)(data[pos] | (data[pos + 1] << 8));
            pos += 2;
            return v;
        }

        public uint U32(string field)
        {
            Need(4, field);
            uint v = BitConverter.ToUInt32(Little(4), 0);
            pos += 4;
            return v;
        }

        public ulong U64(string field)
        {
            Need(8, field);
            ulong v = BitConverter.ToUInt64(Little(8), 0);
            pos += 8;
            return v;
        }

        public long I64(string field) { return (long)U64(field); }

        byte[] Little(int n)
        {
            var b = new byte[n];
            Array.Copy(data, pos, b, 0, n);
            if (!BitConverter.IsLittleEndian) Array.Reverse(b);
            return b;
        }

        public float F32(string field)
        {
            int at = FrameOffset;
            Need(4, field);
            float v = BitConverter.ToSingle(Little(4), 0);
            pos += 4;
            if (float.IsNaN(v) || float.IsInfinity(v))
                throw new DecodeException(RejectCode.NonFinite, at, field + " is not finite");
            return v;
        }

        public double F64(string field)
        {
            int at = FrameOffset;
            Need(8, field);
            double v = BitConverter.ToDouble(Little(8), 0);
            pos += 8;
            if (double.IsNaN(v) || double.IsInfinity(v))
                throw new DecodeException(RejectCode.NonFinite, at, field + " is not finite");
            return v;
        }

        public Vec3 Vec3(string field)
        {
            return new Vec3(F32(field + ".x"), F32(field + ".y"), F32(field + ".z"));
        }

        /// <summary>A quaternion; with <paramref name="unit"/>, its norm must be 1 ± 0.01.</summary>
        public Quat Quat(string field, bool unit)
        {
            int at = FrameOffset;
            var q = new Quat(F32(field + ".x"), F32(field + ".y"), F32(field + ".z"), F32(field + ".w"));
            if (unit)
            {
                double norm = Math.Sqrt((double)q.X * q.X + (double)q.Y * q.Y + (double)q.Z * q.Z + (double)q.W * q.W);
                if (Math.Abs(norm - 1.0) > Wire.UnitTolerance)
                    throw new DecodeException(RejectCode.NotUnitQuaternion, at,
                        field + " is not a unit quaternion (norm " + norm.ToString("G4") + ")");
            }
            return q;
        }

        public string Str(string field)
        {
            int at = FrameOffset;
            int n = U16(field);
            Need(n, field);
            if (n > Wire.MaxString)
                throw new DecodeException(RejectCode.InvalidString, at, field + " is longer than 1024 bytes");
            string s;
            try
            {
                s = new UTF8Encoding(false, true).GetString(data, pos, n);
            }
            catch (ArgumentException)
            {
                throw new DecodeException(RejectCode.InvalidString, at, field + " is not UTF-8");
            }
            pos += n;
            return s;
        }

        public byte[] Blob(string field)
        {
            uint n = U32(field);
            if (n > end - pos) throw new DecodeException(RejectCode.Truncated, FrameOffset, field + " ends early");
            var b = new byte[n];
            Array.Copy(data, pos, b, 0, (int)n);
            pos += (int)n;
            return b;
        }

        /// <summary>An enum byte that must be at most <paramref name="max"/>.</summary>
        public byte Enum(string field, int max)
        {
            int at = FrameOffset;
            byte v = U8(field);
            if (v > max) throw new DecodeException(RejectCode.InvalidValue, at, field + " has no value " + v);
            return v;
        }

        /// <summary>Fails with trailing_bytes unless every byte was read.</summary>
        public void End()
        {
            if (pos != end)
                throw new DecodeException(RejectCode.TrailingBytes, FrameOffset, (end - pos) + " bytes follow the last field");
        }
    }

    /// <summary>Protocol constants.</summary>
    public static class Wire
    {
        public const ushort Version = 1;
        public const int HeaderLength = 16;
        public const uint MaxPayload = 32u * 1024 * 1024;
        public const int MaxString = 1024;
        public const double UnitTolerance = 0.01;
    }
}
